// mpirecon's load balance for PoissonRecon's server (scripts/patch_poissonrecon.py copies this
// file beside PointPartition.inl, which includes it inside namespace PointPartition).
//
// The server cuts the 2^p partitions (their point counts, in order) into k slabs of whole
// partitions, at least one each. Upstream's search (_DynamicProgrammingPartition with
// MaxEnergy, above) picks, of all the cuts, the one whose slabs' squared counts, sorted largest
// first, are least lexicographically, and of equal ones the least first cut, then the least
// second, and so on. It memoizes a vector of k+1 doubles for every state it visits and
// builds an n x n table of energies first: at 2^11 partitions and 1,309 slabs that is minutes
// and gigabytes, serial, before any client starts. This search returns the same cuts:
//
// 1. Squares of counts order as the counts do (exactly, while a slab's count is below 2^53,
//    which upstream's double sums need too), so it compares the counts, as integers.
// 2. B, the least possible largest slab, by bisection: a greedy pass says whether the
//    partitions fit in k slabs of at most B points. Any cut with a slab above B loses to the
//    optimum at its first element, so only slabs of at most B are looked at. The states that
//    remain (the start of a slab, the slabs left) form one interval of starts per count of
//    slabs left: those reachable from the first partition and able to finish at the last one.
// 3. Level by level from the last slab, each start's best next cut. The sorted counts of a
//    state are those of its first slab and of its next state's, so two candidates compare by
//    the largest count whose multiplicity differs. The best (least) next cut does not decrease
//    as the start increases (the squares' quadrangle inequality), so each level is solved by
//    divide and conquer over the starts, scanning each start's candidates left to right and
//    keeping the first of equal ones, as upstream does.
// 4. Each state's counts are a persistent binary trie over the counts' bits (a new state is
//    its next state's trie with one count added: bits+1 new nodes), whose nodes hold the sum
//    of their counts' 64-bit hashes. Two candidates compare in one walk down both tries,
//    following the higher half wherever its hashes differ. Equal hashes are taken as equal
//    multisets: a wrong answer needs a 64-bit collision (odds about 2^-64 per comparison).
//    Tries no state still reaches are compacted away as the levels go.
// Memory: one trie path per state of the current levels and 4 B per state for the cuts.

struct MpireconBalanceStats
{
	unsigned long long largest = 0;  // B: the least possible largest slab's points
	size_t states = 0;               // states looked at (the intervals' sizes, over the levels)
	size_t comparisons = 0;
	size_t peakNodes = 0;            // the most trie nodes held at once
	size_t peakBytes = 0;            // the most bytes the search held at once (tries, cuts, sums)
	double seconds = 0;
};

namespace MpireconBalance
{
	typedef unsigned long long Count;

	inline unsigned long long Hash( Count v )
	{
		unsigned long long z = v + 0x9E3779B97F4A7C15ULL;
		z = ( z ^ ( z>>30 ) ) * 0xBF58476D1CE4E5B9ULL;
		z = ( z ^ ( z>>27 ) ) * 0x94D049BB133111EBULL;
		return ( z ^ ( z>>31 ) ) | 1ULL;
	}

	// Persistent multisets of counts in [0,2^bits): node 0 is the empty set at every depth; a
	// leaf keeps its multiplicity in _low and _LEAF in _high
	struct Tries
	{
		static const uint32_t _LEAF = 0xFFFFFFFFu;
		unsigned int bits;
		std::vector< unsigned long long > _hash;
		std::vector< uint32_t > _low , _high;

		Tries( unsigned int bits ) : bits(bits) , _hash(1,0) , _low(1,0) , _high(1,0) {}

		size_t nodes( void ) const { return _hash.size(); }
		size_t bytes( void ) const { return _hash.capacity()*sizeof( unsigned long long ) + ( _low.capacity() + _high.capacity() )*sizeof( uint32_t ); }

		uint32_t _add( unsigned long long hash , uint32_t low , uint32_t high )
		{
			if( _hash.size()>=_LEAF ) MK_THROW( "mpirecon: the load balance's tries outgrew 32-bit indices" );
			_hash.push_back( hash ) , _low.push_back( low ) , _high.push_back( high );
			return (uint32_t)( _hash.size()-1 );
		}

		// root with v added: a new path from the root to v's leaf
		uint32_t insert( uint32_t root , Count v )
		{
			std::vector< uint32_t > path( bits+1 );
			path[0] = root;
			for( unsigned int d=0 ; d<bits ; d++ ) path[d+1] = ( ( v>>(bits-1-d) ) & 1 ) ? _high[ path[d] ] : _low[ path[d] ];
			unsigned long long h = Hash( v );
			uint32_t node = _add( _hash[ path[bits] ] + h , _low[ path[bits] ] + 1 , _LEAF );
			for( int d=(int)bits-1 ; d>=0 ; d-- )
			{
				uint32_t old = path[d];
				if( ( v>>(bits-1-d) ) & 1 ) node = _add( _hash[old] + h , _low[old] , node );
				else                        node = _add( _hash[old] + h , node , _high[old] );
			}
			return node;
		}

		// <0, 0 or >0 as (r1 with a) sorted largest first is lexicographically less than, equal
		// to or greater than (r2 with b): fewer of the largest count whose multiplicity differs
		int compare( uint32_t r1 , Count a , uint32_t r2 , Count b ) const
		{
			unsigned long long ha = Hash( a ) , hb = Hash( b );
			if( _hash[r1]+ha==_hash[r2]+hb ) return 0;
			bool hasA = true , hasB = true;
			for( unsigned int d=0 ; d<bits ; d++ )
			{
				bool highA = ( a>>(bits-1-d) ) & 1 , highB = ( b>>(bits-1-d) ) & 1;
				unsigned long long h1 = _hash[ _high[r1] ] + ( hasA && highA ? ha : 0 );
				unsigned long long h2 = _hash[ _high[r2] ] + ( hasB && highB ? hb : 0 );
				if( h1!=h2 ) r1 = _high[r1] , r2 = _high[r2] , hasA = hasA && highA , hasB = hasB && highB;
				else         r1 = _low [r1] , r2 = _low [r2] , hasA = hasA && !highA , hasB = hasB && !highB;
			}
			unsigned long long m1 = _low[r1] + ( hasA ? 1 : 0 ) , m2 = _low[r2] + ( hasB ? 1 : 0 );
			return m1<m2 ? -1 : ( m1>m2 ? 1 : 0 );
		}

		// keeps the nodes that the roots reach (renumbering the roots); children are made
		// before their parents, so one pass down marks and one pass up renumbers
		void compact( std::vector< uint32_t > &roots )
		{
			std::vector< char > keep( _hash.size() , 0 );
			keep[0] = 1;
			for( uint32_t r : roots ) keep[r] = 1;
			for( size_t i=_hash.size()-1 ; i>0 ; i-- ) if( keep[i] && _high[i]!=_LEAF ) keep[ _low[i] ] = keep[ _high[i] ] = 1;
			std::vector< uint32_t > index( _hash.size() , 0 );
			size_t count = 0;
			for( size_t i=0 ; i<_hash.size() ; i++ ) if( keep[i] )
			{
				index[i] = (uint32_t)count;
				_hash[count] = _hash[i];
				_low [count] = _high[i]==_LEAF ? _low[i] : index[ _low[i] ];
				_high[count] = _high[i]==_LEAF ? _LEAF : index[ _high[i] ];
				count++;
			}
			_hash.resize( count ) , _low.resize( count ) , _high.resize( count );
			_hash.shrink_to_fit() , _low.shrink_to_fit() , _high.shrink_to_fit();
			for( uint32_t &r : roots ) r = index[r];
		}
	};

	// the fewest slabs of at most B points that [0,n) needs (n+1 when one partition is above B)
	inline size_t FewestSlabs( const std::vector< Count > &sums , Count B )
	{
		size_t n = sums.size()-1 , slabs = 0 , end = 0;
		for( size_t start=0 ; start<n ; start=end , slabs++ )
		{
			if( sums[start+1]-sums[start]>B ) return n+1;
			end = std::max< size_t >( end , start+1 );
			while( end<n && sums[end+1]-sums[start]<=B ) end++;
		}
		return slabs;
	}

	// the cuts: where each slab but the first starts
	inline std::vector< unsigned int > Cuts( const std::vector< size_t > &counts , unsigned int slabs , MpireconBalanceStats &stats )
	{
		auto t0 = std::chrono::steady_clock::now();
		const size_t n = counts.size() , k = slabs;
		if( k==0 || k>n ) MK_THROW( "mpirecon: cannot cut " , n , " partitions into " , k , " slabs of at least one partition each" );
		std::vector< Count > sums( n+1 , 0 );
		for( size_t i=0 ; i<n ; i++ ) sums[i+1] = sums[i] + (Count)counts[i];
		if( sums[n]>=( 1ULL<<53 ) ) MK_THROW( "mpirecon: the load balance compares counts below 2^53 points only (upstream's double sums need that too): " , sums[n] );

		// 2. the least largest slab, and the states that can still be part of a cut within it
		Count B = 0 , top = sums[n];
		for( size_t i=0 ; i<n ; i++ ) B = std::max< Count >( B , (Count)counts[i] );
		while( B<top ){ Count mid = B + ( top-B )/2; if( FewestSlabs( sums , mid )<=k ) top = mid; else B = mid+1; }
		stats.largest = B;
		std::vector< uint32_t > reach( n ) , fewestAfter( n+1 , 0 ) , fewestBefore( n+1 , 0 );
		for( size_t s=0 , e=1 ; s<n ; s++ )
		{
			e = std::max< size_t >( e , s+1 );
			while( e<n && sums[e+1]-sums[s]<=B ) e++;
			reach[s] = (uint32_t)e;  // the furthest end of a slab that starts at s
		}
		for( size_t s=n ; s-->0 ; ) fewestAfter[s] = fewestAfter[ reach[s] ] + 1;
		for( size_t e=1 , s=0 ; e<=n ; e++ )
		{
			while( sums[e]-sums[s]>B ) s++;
			fewestBefore[e] = fewestBefore[s] + 1;
		}
		// level j (slabs left, counting the one at the start): starts in [lo[j], hi[j]]
		std::vector< size_t > lo( k+1 ) , hi( k+1 );
		for( size_t j=1 ; j<=k ; j++ )
		{
			// fewestAfter does not increase with the start, fewestBefore does not decrease
			size_t first = std::partition_point( fewestAfter.begin() , fewestAfter.begin()+n , [&]( uint32_t f ){ return f>j; } ) - fewestAfter.begin();
			size_t last = std::partition_point( fewestBefore.begin() , fewestBefore.begin()+n , [&]( uint32_t f ){ return f<=k-j; } ) - fewestBefore.begin();
			lo[j] = std::max< size_t >( first , k-j ) , hi[j] = std::min< size_t >( last-1 , n-j );
			if( last==0 || lo[j]>hi[j] ) MK_THROW( "mpirecon: the load balance found no start for " , j , " slabs left" );
		}
		if( lo[k]!=0 || hi[k]!=0 ) MK_THROW( "mpirecon: the load balance's first slab does not start at 0" );

		// 3. level by level, each start's best next cut; 4. the tries
		unsigned int bits = 1;
		while( bits<63 && ( B>>bits ) ) bits++;
		Tries tries( bits );
		std::vector< size_t > offset( k+2 , 0 );
		for( size_t j=1 ; j<=k ; j++ ) offset[j+1] = offset[j] + ( hi[j]-lo[j]+1 );
		stats.states = offset[k+1];
		std::vector< uint32_t > next( offset[k+1] , 0 );  // a state's best next cut
		std::vector< uint32_t > previous( hi[1]-lo[1]+1 ) , current;
		for( size_t s=lo[1] ; s<=hi[1] ; s++ ) previous[s-lo[1]] = tries.insert( 0 , sums[n]-sums[s] );
		size_t liveNodes = tries.nodes();
		auto held = [&]( void ){ return tries.bytes() + ( next.capacity() + previous.capacity() + current.capacity() + 3*(n+1) )*sizeof( uint32_t ) + ( sums.size() + 3*lo.size() )*sizeof( size_t ); };
		stats.peakNodes = tries.nodes() , stats.peakBytes = held();
		for( size_t j=2 ; j<=k ; j++ )
		{
			current.assign( hi[j]-lo[j]+1 , 0 );
			const size_t plo = lo[j-1] , phi = hi[j-1];
			// starts [a,b] whose best next cuts lie in [oa,ob]
			std::function< void ( size_t , size_t , size_t , size_t ) > solve = [&]( size_t a , size_t b , size_t oa , size_t ob )
			{
				if( a>b ) return;
				size_t s = a + ( b-a )/2;
				size_t x0 = std::max< size_t >( std::max< size_t >( oa , s+1 ) , plo ) , x1 = std::min< size_t >( std::min< size_t >( ob , reach[s] ) , phi );
				if( x0>x1 ) MK_THROW( "mpirecon: the load balance found no next cut for start " , s , " with " , j , " slabs left" );
				size_t best = x0;
				for( size_t x=x0+1 ; x<=x1 ; x++ )
				{
					stats.comparisons++;
					if( tries.compare( previous[x-plo] , sums[x]-sums[s] , previous[best-plo] , sums[best]-sums[s] )<0 ) best = x;
				}
				next[ offset[j] + s-lo[j] ] = (uint32_t)best;
				current[s-lo[j]] = tries.insert( previous[best-plo] , sums[best]-sums[s] );
				if( s>a ) solve( a , s-1 , oa , best );
				solve( s+1 , b , best , ob );
			};
			solve( lo[j] , hi[j] , plo , phi );
			previous.swap( current );
			stats.peakNodes = std::max< size_t >( stats.peakNodes , tries.nodes() ) , stats.peakBytes = std::max< size_t >( stats.peakBytes , held() );
			// the tries of the levels before are garbage but for what this level's share
			if( 2*tries.nodes()>3*liveNodes + ( (size_t)1<<16 ) )
			{
				// the compaction's marks and new indices: 5 B a node, for a moment
				stats.peakBytes = std::max< size_t >( stats.peakBytes , held() + tries.nodes()*( sizeof( char ) + sizeof( uint32_t ) ) );
				tries.compact( previous ) , liveNodes = tries.nodes();
			}
			std::vector< uint32_t >().swap( current );
		}
		std::vector< unsigned int > cuts;
		for( size_t j=k , s=0 ; j>=2 ; j-- ) s = next[ offset[j] + s-lo[j] ] , cuts.push_back( (unsigned int)s );
		stats.seconds = std::chrono::duration< double >( std::chrono::steady_clock::now()-t0 ).count();
		return cuts;
	}
}
