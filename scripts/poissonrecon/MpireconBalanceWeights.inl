// mpirecon's weights for the server's load balance (scripts/patch_poissonrecon.py copies this
// file beside PointPartitionClientServer.inl, which includes it before the partition).
//
// Upstream's server cuts the 2^p partitions into slabs of even points. A client's memory and
// time follow its slab's surface too (its octree refines where the surface is), and a slab of
// sparse ground holds more surface for its points: at 8 copies of the example block two wide,
// the largest slab's surface was 1.41x the mean slab's and its client took 1.27x the memory of
// one copy's (docs/performance.md, "Weak scaling of memory"). With MPIRECON_BALANCE_WEIGHTS
// naming a file of one whole number per partition (text, whitespace between), each
// partition's count is balanced as its points plus that number (what else the partition
// costs a client, in points: mpirecon/poissonrecon/weights.py). Only the cuts change: every
// point goes where it went, each partition's points are counted as before. Without the
// variable nothing changes.

inline std::vector< size_t > _MpireconBalanceCounts( const std::vector< size_t > &points )
{
	const char *path = getenv( "MPIRECON_BALANCE_WEIGHTS" );
	if( !path || !path[0] ) return points;
	std::ifstream in( path );
	if( !in ) MK_THROW( "mpirecon: cannot read the load balance's weights: " , path );
	std::vector< size_t > counts = points;
	size_t added = 0 , read = 0;
	unsigned long long w;
	while( in >> w )
	{
		if( read>=counts.size() ) MK_THROW( "mpirecon: more load balance weights than the " , counts.size() , " partitions in " , path );
		counts[read++] += (size_t)w , added += (size_t)w;
	}
	if( !in.eof() ) MK_THROW( "mpirecon: a load balance weight that is not a whole number in " , path );
	if( read!=counts.size() ) MK_THROW( "mpirecon: " , read , " load balance weights for " , counts.size() , " partitions in " , path );
	// (mpirecon reads this line in the server's log)
	std::cout << "mpirecon: load balance weighted: " << added << " added over " << counts.size() << " partitions" << std::endl;
	return counts;
}
