// mpirecon's partition files for PoissonRecon's clients (scripts/patch_poissonrecon.py copies
// this file beside PointPartitionClientServer.inl, which includes it before the partition).
//
// Upstream's client, for each slab's connection, opens one file for every one of the 2^p
// partitions at once (each with a buffer of 16,384 points) and writes that connection's
// share of the points into them; the merge then opens every connection's file of every
// partition it merges. At 2^11 partitions and 1,309 slabs that is about 2.7 million files
// created and as many opened, most of them empty, on a shared file system. Here a
// connection's file of a partition is made when its first points are written, and only
// while a buffer is written (one file open at a time); the buffers together hold at most
// _MPIRECON_BUFFER_BYTES, or MPIRECON_PARTITION_BUFFER_BYTES where that is set (then the
// largest is written: the tests make it small, so that files are appended to). The server
// tells each merge which
// connections have points in its partitions and how many points each partition has; the
// merge reads those connections' files, the same points in the same order as upstream's
// (each file holds its connection's points of that partition in the order read), and checks
// the count. MPIRECON_PARTITION_FILES=upstream keeps upstream's files, for the tests.

static const size_t _MPIRECON_BUFFER_BYTES = (size_t)1<<26;

inline size_t _MpireconBufferBytes( void )
{
	const char *value = getenv( "MPIRECON_PARTITION_BUFFER_BYTES" );
	long long bytes = value ? atoll( value ) : 0;
	return bytes>0 ? (size_t)bytes : _MPIRECON_BUFFER_BYTES;
}

inline bool _MpireconUpstreamPartitionFiles( void )
{
	const char *value = getenv( "MPIRECON_PARTITION_FILES" );
	std::string how = value ? std::string( value ) : std::string( "bounded" );
	if( how!="bounded" && how!="upstream" ) MK_THROW( "MPIRECON_PARTITION_FILES must be bounded or upstream, not " , how );
	return how=="upstream";
}

template< typename Factory >
struct _MpireconPartitionWriter
{
	using Vertex = typename Factory::VertexType;

	_MpireconPartitionWriter( std::string dir , std::string header , unsigned int clientIndex , unsigned int partitions , unsigned int filesPerDir , const Factory &factory , size_t bufferPoints )
		: _dir(dir) , _header(header) , _clientIndex(clientIndex) , _partitions(partitions) , _filesPerDir(filesPerDir) , _factory(factory) , _buffers(partitions) , _made(partitions,false)
	{
		_budget = _MpireconBufferBytes();
		_elementSize = _factory.bufferSize();
		_bufferBytes = std::max< size_t >( bufferPoints , 1 ) * _elementSize;
		_properties.resize( _factory.plyWriteNum() );
		for( unsigned int i=0 ; i<_factory.plyWriteNum() ; i++ ) _properties[i] = _factory.plyWriteProperty(i);
	}

	void write( unsigned int s , const Vertex &v )
	{
		std::vector< char > &buffer = _buffers[s];
		size_t at = buffer.size();
		buffer.resize( at + _elementSize );
		_factory.toBuffer( v , &buffer[at] );
		_buffered += _elementSize , _points++;
		_mostBuffered = std::max< size_t >( _mostBuffered , _buffered );
		if( buffer.size()>=_bufferBytes ) _flush( s );
		else if( _buffered>_budget )
		{
			unsigned int largest = 0;
			for( unsigned int i=1 ; i<_partitions ; i++ ) if( _buffers[i].size()>_buffers[largest].size() ) largest = i;
			_flush( largest );
		}
	}

	// every buffer written: then the files are complete
	void finish( void ){ for( unsigned int s=0 ; s<_partitions ; s++ ) if( _buffers[s].size() ) _flush( s ); }

	size_t files( void ) const { return _files; }
	size_t writes( void ) const { return _writes; }
	size_t points( void ) const { return _points; }
	size_t mostBuffered( void ) const { return _mostBuffered; }

protected:
	std::string _dir , _header;
	unsigned int _clientIndex , _partitions , _filesPerDir;
	const Factory &_factory;
	size_t _elementSize , _bufferBytes , _budget , _buffered = 0 , _mostBuffered = 0 , _files = 0 , _writes = 0 , _points = 0;
	std::vector< PlyProperty > _properties;
	std::vector< std::vector< char > > _buffers;
	std::vector< bool > _made;

	void _flush( unsigned int s )
	{
		std::string name = PointPartition::FileName( _dir , _header , _clientIndex , s , _partitions , _filesPerDir );
		FILE *fp = fopen( name.c_str() , _made[s] ? "ab" : "wb" );
		if( !fp ) MK_THROW( "Could not open file for writing: " , name );
		if( !_made[s] ) PointPartition::WritePLYProperties( fp , _properties ) , _made[s] = true , _files++;
		std::vector< char > &buffer = _buffers[s];
		bool written = fwrite( buffer.data() , 1 , buffer.size() , fp )==buffer.size();
		if( fclose( fp ) || !written ) MK_THROW( "Could not write the points of partition " , s , " to " , name );
		_buffered -= buffer.size() , _writes++;
		std::vector< char >().swap( buffer );
	}
};

// the partitions [range) of the connections that have points there, in the connections' order,
// into one file each; expected: each partition's points, as the server summed them
template< typename Real , unsigned int Dim , typename Factory >
void _MpireconMergeSlabs( std::string inDir , std::string outDir , std::string header , const std::vector< unsigned int > &contributors , const std::vector< size_t > &expected , std::pair< unsigned int , unsigned int > slabRange , unsigned int slabs , unsigned int filesPerDir , const Factory &factory , size_t bufferSize )
{
	using Vertex = typename Factory::VertexType;
	Vertex v = factory();
	if( expected.size()!=slabRange.second-slabRange.first ) MK_THROW( "mpirecon: the server sent " , expected.size() , " partition counts for " , slabRange.second-slabRange.first , " partitions" );
	size_t files = 0;
	for( unsigned int s=slabRange.first ; s<slabRange.second ; s++ )
	{
		std::string outFileName = PointPartition::FileName( outDir , header , s , slabs , filesPerDir );
		PointPartition::BufferedBinaryOutputDataStream< Factory > outStream( outFileName.c_str() , factory , bufferSize );
		size_t count = 0;
		for( unsigned int c : contributors )
		{
			std::string inFileName = PointPartition::FileName( inDir , header , c , s , slabs , filesPerDir );
			if( !std::filesystem::exists( inFileName ) ) continue;  // no points of this connection here
			PointPartition::BufferedBinaryInputDataStream< Factory > inStream( inFileName.c_str() , factory , bufferSize );
			while( inStream.read( v ) ) outStream.write( v ) , count++;
			files++;
		}
		if( count!=expected[s-slabRange.first] ) MK_THROW( "mpirecon: partition " , s , " merged " , count , " points where the clients counted " , expected[s-slabRange.first] );
	}
	std::cout << "mpirecon: merged partitions [ " << slabRange.first << " , " << slabRange.second << " ) from " << files << " files of " << contributors.size() << " connections" << std::endl;
}
