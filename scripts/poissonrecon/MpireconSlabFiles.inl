// mpirecon's slab files for PoissonRecon's merge (scripts/patch_poissonrecon.py copies this file
// beside MergePlyClientServer.inl, which includes it before its server's merge).
//
// With --keepSeparate, upstream's merge still passes the whole mesh through the server: each
// client rewrites its slab's polygons into a temporary file, then the server reads every
// slab's vertices (averaging the vertices two neighbouring slabs share) and copies every
// slab's polygons into the slab files it writes. At the reference scale that is a
// 700-million-vertex mesh read and written by one process. Here the server only reads the
// slabs' headers (for the index type and the counts) and sends each client what its slab's
// file needs: its name and header comments, the neighbours' files and how many vertices it
// shares with each. The client then writes that file itself: the shared vertices averaged as
// the server averages them (the earlier slab's plus the later slab's, over 2, in Real), its
// other vertices and its polygons copied, so the file has the same bytes as the server's.
// MPIRECON_SLAB_FILES=upstream (in the server's environment) keeps upstream's merge, for the
// tests.

inline bool _MpireconClientsWriteSlabs( void )
{
	const char *value = getenv( "MPIRECON_SLAB_FILES" );
	std::string how = value ? std::string( value ) : std::string( "clients" );
	if( how!="clients" && how!="upstream" ) MK_THROW( "MPIRECON_SLAB_FILES must be clients or upstream, not " , how );
	return how=="clients";
}

// What the server tells a client of its slab's file (nothing but `write` when the server
// writes the files itself)
struct _MpireconSlabJob
{
	unsigned char write = 0;
	std::string out , previous , next;  // previous, next: the neighbours' files ("" at an end)
	unsigned int before = 0 , after = 0;  // the vertices shared with the previous and the next slab
	size_t vertices = 0 , faces = 0;
	std::vector< std::string > comments;

	void send( BinaryStream &stream ) const
	{
		stream.write( write );
		if( !write ) return;
		stream.write( out ) , stream.write( previous ) , stream.write( next );
		stream.write( before ) , stream.write( after ) , stream.write( vertices ) , stream.write( faces );
		stream.write( comments.size() );
		for( unsigned int i=0 ; i<comments.size() ; i++ ) stream.write( comments[i] );
	}

	void receive( BinaryStream &stream )
	{
		if( !stream.read( write ) ) MK_THROW( "Failed to read the slab file's job" );
		if( !write ) return;
		size_t count = 0;
		bool ok = stream.read( out ) && stream.read( previous ) && stream.read( next );
		ok = ok && stream.read( before ) && stream.read( after ) && stream.read( vertices ) && stream.read( faces );
		ok = ok && stream.read( count );
		comments.resize( ok ? count : 0 );
		for( unsigned int i=0 ; i<comments.size() && ok ; i++ ) ok = stream.read( comments[i] );
		if( !ok ) MK_THROW( "Failed to read the slab file's job" );
	}
};

// A slab's file opened for its vertices, read with the factory's properties (as the server
// reads it), positioned at vertex `first`
template< typename Factory >
PlyFile *_MpireconOpenVertices( const Factory &factory , std::string fileName , size_t first , size_t &vertices )
{
	int ft;
	std::vector< std::tuple< std::string , size_t , std::vector< PlyProperty > > > elems;
	PlyFile *ply = PLY::ReadHeader( fileName , ft , elems );
	if( !ply || elems.empty() || std::get<0>( elems[0] )!=std::string( "vertex" ) ) MK_THROW( "No vertices in " , fileName );
	vertices = std::get<1>( elems[0] );
	if( first>vertices ) MK_THROW( "Asked for vertex " , first , " of " , vertices , " in " , fileName );
	for( unsigned int j=0 ; j<factory.plyWriteNum() ; j++ )
	{
		PlyProperty property;
		if constexpr( Factory::IsStaticallyAllocated() ) property = factory.plyStaticWriteProperty(j);
		else                                             property = factory.plyWriteProperty(j);
		ply->get_property( std::string( "vertex" ) , &property );
	}
	if( first && fseek( ply->fp , (long)( first*SizeOnDisk( factory ) ) , SEEK_CUR ) ) MK_THROW( "Failed to seek in " , fileName );
	return ply;
}

template< typename Factory >
void _MpireconGetVertex( const Factory &factory , PlyFile *ply , typename Factory::VertexType &v , Pointer( char ) buffer )
{
	if constexpr( Factory::IsStaticallyAllocated() ) ply->get_element( (void*)&v );
	else
	{
		ply->get_element( PointerAddress( buffer ) );
		factory.fromBuffer( buffer , v );
	}
}

template< typename Factory >
void _MpireconPutVertex( const Factory &factory , PlyFile *ply , typename Factory::VertexType &v , Pointer( char ) buffer )
{
	if constexpr( Factory::IsStaticallyAllocated() ) ply->put_element( (void*)&v );
	else
	{
		factory.toBuffer( v , buffer );
		ply->put_element( PointerAddress( buffer ) );
	}
}

// `count` vertices of `mine` (read next) averaged with those of the neighbour's file `other`
// from its vertex `first`: ( earlier slab's + later slab's ) / 2, as the server computes them
template< typename Real , typename Factory >
void _MpireconShared( const Factory &factory , PlyFile *mine , PlyFile *out , std::string other , size_t first , unsigned int count , bool otherIsEarlier , Pointer( char ) buffer )
{
	if( !count ) return;
	size_t otherVertices;
	PlyFile *theirs = _MpireconOpenVertices( factory , other , first , otherVertices );
	if( first+count>otherVertices ) MK_THROW( "The slab shares " , count , " vertices with " , other , ", which has " , otherVertices );
	typename Factory::VertexType v = factory() , w = factory();
	for( unsigned int j=0 ; j<count ; j++ )
	{
		_MpireconGetVertex( factory , mine , v , buffer );
		_MpireconGetVertex( factory , theirs , w , buffer );
		typename Factory::VertexType merged = otherIsEarlier ? ( w + v ) / (Real)2. : ( v + w ) / (Real)2.;
		_MpireconPutVertex( factory , out , merged , buffer );
	}
	delete theirs;
}

template< typename Real , typename Index , typename Factory >
void _MpireconWriteSlab( const Factory &factory , std::string in , const _MpireconSlabJob &job , size_t bufferSize )
{
	std::vector< std::tuple< std::string , size_t , std::vector< PlyProperty > > > elems(2);
	std::get<0>( elems[0] ) = std::string( "vertex" );
	std::get<1>( elems[0] ) = job.vertices;
	std::get<2>( elems[0] ).resize( factory.plyWriteNum() );
	for( unsigned int i=0 ; i<factory.plyWriteNum() ; i++ )
		if constexpr( Factory::IsStaticallyAllocated() ) std::get<2>( elems[0] )[i] = factory.plyStaticWriteProperty(i);
		else                                             std::get<2>( elems[0] )[i] = factory.plyWriteProperty(i);
	std::get<0>( elems[1] ) = std::string( "face" );
	std::get<1>( elems[1] ) = job.faces;
	std::get<2>( elems[1] ).resize(1);
	std::get<2>( elems[1] )[0] = PLY::Face< Index >::Properties[0];
	PlyFile *out = PLY::WriteHeader( job.out , PLY_BINARY_NATIVE , elems , job.comments );
	if( !out ) MK_THROW( "Failed to write " , job.out );

	size_t vertices;
	PlyFile *mine = _MpireconOpenVertices( factory , in , 0 , vertices );
	if( vertices!=job.vertices || job.before+job.after>vertices ) MK_THROW( "The server counted " , job.vertices , " vertices in " , in , " (" , job.before , " + " , job.after , " shared), which has " , vertices );
	Pointer( char ) buffer = NewPointer< char >( factory.bufferSize() );
	out->put_element_setup( std::string( "vertex" ) );
	if( job.before )
	{
		size_t previousVertices;
		delete _MpireconOpenVertices( factory , job.previous , 0 , previousVertices );
		_MpireconShared< Real >( factory , mine , out , job.previous , previousVertices-job.before , job.before , true , buffer );
	}
	_Copy( out->fp , mine->fp , ( vertices-job.before-job.after )*SizeOnDisk( factory ) , bufferSize );
	_MpireconShared< Real >( factory , mine , out , job.next , 0 , job.after , false , buffer );
	DeletePointer( buffer );

	// the polygons, as the client's file has them (the server's offset is 0 for separate slabs)
	out->put_element_setup( std::string( "face" ) );
	std::vector< Index > indices;
	for( size_t i=0 ; i<job.faces ; i++ )
	{
		int n;
		if( fread( &n , sizeof(int) , 1 , mine->fp )!=1 || n<0 ) MK_THROW( "Failed to read polygon " , i , " of " , in );
		indices.resize( n );
		if( n && fread( &indices[0] , sizeof(Index) , n , mine->fp )!=(size_t)n ) MK_THROW( "Failed to read polygon " , i , " of " , in );
		if( fwrite( &n , sizeof(int) , 1 , out->fp )!=1 || ( n && fwrite( &indices[0] , sizeof(Index) , n , out->fp )!=(size_t)n ) ) MK_THROW( "Failed to write " , job.out );
	}
	delete mine;
	delete out;
}

template< typename Real , typename Factory >
void _MpireconWriteSlabFile( const Factory &factory , std::string in , _IndexType idxType , const _MpireconSlabJob &job , size_t bufferSize )
{
	switch( idxType )
	{
		case INT:       _MpireconWriteSlab< Real ,          int >( factory , in , job , bufferSize ) ; break;
		case U_INT:     _MpireconWriteSlab< Real , unsigned int >( factory , in , job , bufferSize ) ; break;
		case LONG_LONG: _MpireconWriteSlab< Real ,    long long >( factory , in , job , bufferSize ) ; break;
		default: MK_THROW( "Unrecognized output index type" );
	}
}
