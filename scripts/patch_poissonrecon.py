# ruff: noqa: E501 - the C++ inserted into the solver keeps its own line lengths
"""Twelve changes that mpirecon makes to PoissonRecon's source before building its distributed
solver (scripts/build_poissonrecon.sh calls this on the unpacked source folder). Each is
mpirecon's own code, in the place upstream's behaviour has to change; each is checked to apply
exactly once, so a new upstream version fails the build loudly instead of building unchanged.

1. Threads as given. The solver sizes its thread pool with std::thread::hardware_concurrency()
   and offers no flag to change it: with several ranks on a node, every client would run one
   thread per hardware thread of the node. Here the pool takes OMP_NUM_THREADS when it is set
   (mpirecon sets it to each client's share of its rank's threads).
2. Never lower the open-file limit. The client sets its soft RLIMIT_NOFILE to
   2 x 2^pDepth + 3 (67 at the default depth 5), also when that is below the limit it had; its
   surface extraction then opens temporary files per thread, and on nodes with more than
   about 30 hardware threads it fails (PoissonRecon issue 308). Here the limit is only raised.
3. A handshake on the server's port. The server accepts the first --count connections on a
   port that anyone who reaches the node can connect to; a stranger's connection (a scanner,
   another job) would take a client's place and hang or corrupt the solve. With
   MPIRECON_SOLVER_TOKEN set (in the environment, not on the command line), each client sends
   the token first, and the server keeps only connections that send it within 10 s; any other
   is closed and the server accepts again. Without the variable nothing changes.
4. Triangles, not polygons. The client extracts its slab of the iso-surface as a polygon mesh
   (triangles and quads, finely mixed); here it triangulates each polygon as the single-process
   PoissonRecon does by default (minimal area, no new vertices), so a slab file is a plain
   triangle list that mpirecon reads in large blocks, and the quads are split by the solver,
   which knows the surface, not by a fan from the first corner.
5. A server whose memory does not grow with the slabs. Upstream's server grew as slabs x
   4^p (about 13 B per slab per cell of the 2^p x 2^p cross-section, whether the surface is
   there or not: docs/performance.md, "The server"), which capped the slabs a problem could
   have. Two things held it. (a) The load balance, which cuts the 2^p partitions into slabs
   of even points (PointPartition.inl), memoizes the best cut of every range [start, end)
   into every number of slabs: 4^p / 2 x slabs entries of 32 B, although every range it
   solves ends at the last partition; here its table is one row per start, the same
   solutions in 1/2^p of the memory, found in the same order. (b) Before its coarse solve
   the server reads each slab's coarse sub-tree and kept, for every slab, the map from that
   client's node indices to its own until the solve ended; it is needed once more only to
   add that slab's constraints and points, so here each map goes to an unlinked file in the
   --tempDir as it is made (4 B a node: an eighth of the sub-tree the server has just read)
   and comes back, renumbered, for that slab alone. The partition and the system solved are
   the same, and so is the mesh, to the byte (benchmarks/server_memory_benchmark.py
   --against an earlier build).
6. An exact load balance in bounded memory. Upstream's search (5a) still keeps, for every state
   it visits, a vector of slabs+1 doubles, and first builds a partitions x partitions table of
   energies: at 2^11 partitions and 1,309 slabs, minutes and gigabytes, serial, before any
   client starts. Here the server calls mpirecon's search (scripts/poissonrecon/
   MpireconBalance.inl, copied beside PointPartition.inl): the same cuts, from the least
   possible largest slab, one interval of starts per level, divide and conquer over them, and
   each state's sorted counts shared in a persistent trie (the file says why each is exact).
   Upstream's search stays, for the tests, with MPIRECON_LOAD_BALANCE=upstream; the server's
   log says which ran, its time and the bytes it held. scripts/poissonrecon/
   PoissonReconBalance.cpp runs the same optimize() alone, on counts from a file.
7. Partition files bounded. Upstream's client opens a file for every one of the 2^p partitions
   per slab's connection, all at once, and its merge opens every connection's file of every
   partition: slabs x 2^p files made and opened (2.7 million at 2^11 with 1,309 slabs), most
   empty. Here (scripts/poissonrecon/MpireconPartitionFiles.inl) a connection's file of a
   partition is made when its first points are written, and open only while a buffer is
   written; the server tells each merge which connections have points in its partitions and
   each partition's count, which the merge checks. The same points in the same order, the
   same mesh to the byte (MPIRECON_PARTITION_FILES=upstream keeps upstream's files, for the
   tests); the clients' logs say how many files they made.
8. No process handles every triangle. With --keepSeparate upstream's merge still passes the
   whole mesh through the server: each client rewrites its slab's polygons to a temporary
   file, and the server reads every slab's vertices and copies every slab's polygons into the
   slab files (at the reference scale a 700-million-vertex mesh through one process). Here
   (scripts/poissonrecon/MpireconSlabFiles.inl) the server reads only the slabs' headers and
   sends each client its slab file's name, header and neighbours; the client writes the file,
   the shared vertices averaged as the server averages them: the same bytes
   (MPIRECON_SLAB_FILES=upstream keeps upstream's merge, for the tests). The server's log
   says who wrote them.
9. The load balance weighted by what a slab costs. Upstream cuts the partitions into slabs of
   even points, but a client's memory and time follow its slab's surface too, and a slab of
   sparse ground holds more surface for its points (the largest slab of 8 copies of the
   example two wide: 1.41x the mean slab's surface, its client 1.27x one copy's memory). With
   MPIRECON_BALANCE_WEIGHTS naming a file of one whole number per partition (scripts/
   poissonrecon/MpireconBalanceWeights.inl), each partition is balanced as its points plus
   that number; mpirecon writes each partition's surface cells in points
   (mpirecon/poissonrecon/weights.py). Only the cuts change; without the variable, nothing.
10. 32-bit node indices. Upstream's client and server #define BIG_DATA, which makes every octree
   node index 64-bit (a tree node's index and every sparse field's index table: 8 B a node per
   field) and turns on 32-bit depths and offsets (USE_DEEP_TREE_NODES: trees deeper than 15).
   A client's slab never nears 2^31 octree nodes (that would take over 60 GB), so here both
   programs keep the deep nodes and index with 32-bit integers: the same arithmetic and the
   same mesh bytes, a client 7-25% smaller and its surface extraction 0.72x the time
   (docs/performance.md, "Per core"). The two change together: they exchange node indices.
11. No padded passes for a slab without padding. The client adds the constraints of its
   padding's points in a second pass over every node of its tree, also when the slab has no
   padding (one slab, or every point inside it); that pass then adds nothing, and here it is
   skipped: the same constraints, to the bit (a sum that starts at +0 never becomes -0).
   MPIRECON_PADDED_PASSES=always runs them anyway, for the tests.
12. Constraints gathered where the coefficients reach. A pass of FEM constraints
   (FEMTree.System.inl, _addFEMConstraints) visits every node at every depth, gathers the
   coefficients in its window (5 x 5 x 5 nodes, degree 1 against the degree-2 normals), and
   gathers the coarser depths' coefficients again for every node. In a padded slab's second
   pass the coefficients sit on the few percent of the nodes near its padding, and nearly
   every gather finds nothing: 2.6-3.7 s of each 2-slab client's solve on the example block.
   Here, where under one node in eight carries a coefficient, each carrier first marks the
   nodes its window reaches (the gather's window turned around), and only those gather; for
   the coarser depths, only the children of the nodes that a non-zero coarser coefficient
   reaches. A node left out would have added no term, or +0 (a sum of zeros), so the
   constraints are the same to the bit (MPIRECON_CONSTRAINT_GATHER=everywhere gathers at every
   node, for the tests); the client's log says how many nodes gathered. A dense pass (the
   interior's) runs as upstream's.

    python scripts/patch_poissonrecon.py PoissonRecon/Src
"""

from __future__ import annotations

import os
import shutil
import sys

# written beside the programs (build/poissonrecon/MPIRECON_PATCH); mpirecon's
# poissonrecon/programs.PATCH_LEVEL names the level it needs
PATCH_LEVEL = "9"
DESCRIPTION = ("threads from OMP_NUM_THREADS, open-file limit never lowered, port handshake, "
               "triangles, the server's memory independent of the slabs (load balance, coarse maps), "
               "an exact load balance in bounded memory, partition files bounded, "
               "slab files written by their clients, the load balance weighted by the slabs' "
               "surface, 32-bit node indices, no padded passes without padding, "
               "constraints gathered where the coefficients reach")

THREADS_OLD = "inline unsigned int ThreadPool::_NumThreads = std::thread::hardware_concurrency();"
THREADS_NEW = """// mpirecon (scripts/patch_poissonrecon.py): the threads the run gives the solver
inline unsigned int _MpireconThreads( void )
{
	const char *value = getenv( "OMP_NUM_THREADS" );
	int n = value ? atoi( value ) : 0;
	return n>0 ? (unsigned int)n : std::thread::hardware_concurrency();
}
inline unsigned int ThreadPool::_NumThreads = _MpireconThreads();"""

LIMIT_OLD = "\trl.rlim_cur = maxFiles+3; \n"
LIMIT_NEW = """\t// mpirecon (scripts/patch_poissonrecon.py): raise the soft limit when needed, never lower it
\tif( rl.rlim_cur<(rlim_t)(maxFiles+3) ) rl.rlim_cur = std::min< rlim_t >( (rlim_t)(maxFiles+3) , rl.rlim_max );
"""

ACCEPT_OLD = "inline Socket AcceptSocket( AcceptorSocket listen )\n"
ACCEPT_NEW = "inline Socket _AcceptAnySocket( AcceptorSocket listen )\n"
CONNECT_OLD = "inline Socket GetConnectSocket( const char* address , int port , int ms , bool progress )\n"
CONNECT_NEW = "inline Socket _ConnectAnySocket( const char* address , int port , int ms , bool progress )\n"
HANDSHAKE = """
// mpirecon (scripts/patch_poissonrecon.py): the run's token on every connection
inline std::string _MpireconToken( void )
{
	const char *token = getenv( "MPIRECON_SOLVER_TOKEN" );
	return token ? std::string( token ) : std::string();
}

// true when the peer sends exactly the token within ``ms`` milliseconds
inline bool _MpireconReadToken( Socket &s , const std::string &token , int ms )
{
	int fd = (int)s->native_handle();
	std::string got( token.size() , '\\0' );
	size_t have = 0;
	auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds( ms );
	while( have<token.size() )
	{
		int left = (int)std::chrono::duration_cast< std::chrono::milliseconds >( deadline - std::chrono::steady_clock::now() ).count();
		if( left<=0 ) return false;
		struct pollfd p;
		p.fd = fd , p.events = POLLIN , p.revents = 0;
		int ready = ::poll( &p , 1 , left );
		if( ready<0 && errno==EINTR ) continue;
		if( ready<=0 ) return false;
		ssize_t n = ::recv( fd , &got[have] , token.size()-have , 0 );
		if( n<0 && ( errno==EAGAIN || errno==EWOULDBLOCK || errno==EINTR ) ) continue;
		if( n<=0 ) return false;
		have += (size_t)n;
	}
	return got==token;
}

inline Socket AcceptSocket( AcceptorSocket listen )
{
	const std::string token = _MpireconToken();
	while( true )
	{
		Socket s = _AcceptAnySocket( listen );
		if( token.empty() || _MpireconReadToken( s , token , 10000 ) ) return s;
		std::cout << "mpirecon: refused a connection that did not send the run's token" << std::endl;
		CloseSocket( s );
	}
}

inline Socket GetConnectSocket( const char* address , int port , int ms , bool progress )
{
	Socket s = _ConnectAnySocket( address , port , ms , progress );
	const std::string token = _MpireconToken();
	if( !token.empty() ) boost::asio::write( *s , boost::asio::buffer( token.data() , token.size() ) );
	return s;
}
"""
# the client's Extract( ... , nonLinearFit , gradientNormals , addBarycenter , polygonMesh ,
# flipOrientation , ... ) call: polygonMesh true there
TRIANGLES_OLD = "\t\t\t\tHasGradients , false , true , false ,\n"
TRIANGLES_NEW = ("\t\t\t\t// mpirecon (scripts/patch_poissonrecon.py): triangles (polygonMesh false)\n"
                 "\t\t\t\tHasGradients , false , false , false ,\n")
# the server's _phase4 (PoissonRecon.server.inl): its map per slab, declared, made (the first
# pass over the slabs), renumbered after the tree is finalized, and used (the second pass)
MAPS_DECLARED_OLD = "\tstd::vector< std::vector< node_index_type > > clientsToServer( _clientSockets.size() );\n"
MAPS_DECLARED_NEW = MAPS_DECLARED_OLD + """\t// mpirecon (scripts/patch_poissonrecon.py): each slab's map waits in a file between the two
\t// passes over the slabs (unlinked at once: nothing is left behind, whatever ends the server)
\tstd::string _mpireconMapsName = std::string( "mpirecon_coarse_maps." ) + std::to_string( (long long)getpid() ) + std::string( ".bin" );
\tif( clientReconInfo.tempDir.length() ) _mpireconMapsName = PointPartition::FileDir( clientReconInfo.tempDir , _mpireconMapsName );
\tFILE *_mpireconMaps = fopen( _mpireconMapsName.c_str() , "w+b" );
\tif( !_mpireconMaps ) MK_THROW( "Failed to open the slabs' coarse maps for writing: " , _mpireconMapsName );
\tremove( _mpireconMapsName.c_str() );
\tstd::vector< size_t > _mpireconMapSizes( _clientSockets.size() , 0 );
\tstd::vector< node_index_type > _mpireconOldToNew;
"""
MAP_MADE_OLD = "\t\tProcessIndices( const_cast< FEMTreeNode * >( &state4.tree.tree() ) , &subNodes[0] );\n\t\tprofiler.update();\n\t\tDeletePointer( subNodes );\n"
MAP_MADE_NEW = MAP_MADE_OLD + """\t\t// mpirecon: this slab's map to the file, out of memory
\t\t_mpireconMapSizes[i] = clientToServer.size();
\t\tif( fwrite( clientToServer.data() , sizeof( node_index_type ) , clientToServer.size() , _mpireconMaps )!=clientToServer.size() ) MK_THROW( "Failed to write the coarse map of slab " , i , " to " , _mpireconMapsName );
\t\tstd::vector< node_index_type >().swap( clientToServer );
"""
MAPS_RENUMBERED_OLD = "\t\tfor( unsigned int i=0 ; i<clientsToServer.size() ; i++ ) for( unsigned int j=0 ; j<clientsToServer[i].size() ; j++ ) clientsToServer[i][j] = oldToNew[ clientsToServer[i][j] ];\n"
MAPS_RENUMBERED_NEW = MAPS_RENUMBERED_OLD + """\t\t// mpirecon: the maps are renumbered as each comes back from the file
\t\t_mpireconOldToNew.swap( oldToNew );
\t\tif( fflush( _mpireconMaps ) || fseek( _mpireconMaps , 0 , SEEK_SET ) ) MK_THROW( "Failed to rewind the slabs' coarse maps: " , _mpireconMapsName );
"""
MAP_USED_OLD = "\t\tstd::vector< node_index_type > &clientToServer = clientsToServer[i];\n\t\tClientServerStream< true > clientStream( _clientSockets[i] , i , clientReconInfo , ClientReconstructionInfo< Real , Dim >::FRONT );\n"
MAP_USED_NEW = """\t\tstd::vector< node_index_type > &clientToServer = clientsToServer[i];
\t\t// mpirecon: this slab's map back from the file (the slabs in the order written), renumbered
\t\t// as upstream renumbers every map after the tree is finalized (an unset entry stays unset)
\t\tclientToServer.resize( _mpireconMapSizes[i] );
\t\tif( fread( clientToServer.data() , sizeof( node_index_type ) , clientToServer.size() , _mpireconMaps )!=clientToServer.size() ) MK_THROW( "Failed to read the coarse map of slab " , i , " from " , _mpireconMapsName );
\t\tfor( size_t j=0 ; j<clientToServer.size() ; j++ ) if( clientToServer[j]!=-1 ) clientToServer[j] = _mpireconOldToNew[ clientToServer[j] ];
\t\tClientServerStream< true > clientStream( _clientSockets[i] , i , clientReconInfo , ClientReconstructionInfo< Real , Dim >::FRONT );
"""
MAP_DONE_OLD = "\t\telse profiler.update();\n\t\tphaseInfo.readBytes += clientStream.ioBytes;\n\t}\n"
MAP_DONE_NEW = """\t\telse profiler.update();
\t\tphaseInfo.readBytes += clientStream.ioBytes;
\t\tstd::vector< node_index_type >().swap( clientToServer );  // mpirecon: this slab's map is done
\t}
\tfclose( _mpireconMaps );
\tstd::vector< node_index_type >().swap( _mpireconOldToNew );
\t{
\t\t// (mpirecon's tests read this line in the server's log)
\t\tsize_t bytes = 0;
\t\tfor( size_t size : _mpireconMapSizes ) bytes += size * sizeof( node_index_type );
\t\tstd::cout << "mpirecon: " << _mpireconMapSizes.size() << " coarse maps held one at a time (" << bytes << " B on disk)" << std::endl;
\t}
"""
# the server's load balance (PointPartition.inl, _DynamicProgrammingPartition): the best cut of
# the partitions [start, end) into slabs is memoized per (start, end, boundaries left), but
# every range it solves ends at the last partition (the recursion only moves start), so a
# table per (start, boundaries left) holds the same solutions in 1/2^p of the memory
BALANCE_TABLE_OLD = """\t\t_solutions.resize( slabs+1 );
\t\tfor( unsigned int start=0 ; start<_solutions.size() ; start++ )
\t\t{
\t\t\t_solutions[start].resize( slabs+1 );
\t\t\tfor( unsigned int end=start+1 ; end<_solutions[start].size() ; end++ ) _solutions[start][end].resize( interiorBoundaries+1 );
\t\t}
"""
BALANCE_TABLE_NEW = """\t\t// mpirecon (scripts/patch_poissonrecon.py): every range solved ends at the last partition,
\t\t// so one solution per start and number of boundaries (upstream: per start and end too,
\t\t// partitions x partitions x slabs of them, which grew the server as slabs x 4^pDepth)
\t\t_solutions.resize( slabs+1 );
\t\tfor( unsigned int start=0 ; start<_solutions.size() ; start++ ) _solutions[start].resize( interiorBoundaries+1 );
\t\t_end = slabs;
"""
BALANCE_SOLUTION_OLD = """\t\tunsigned int start = 0 , end = (unsigned int)_solutions[0].size()-1;
\t\tunsigned int interiorBoundaries = (unsigned int)_solutions[start][end].size()-1;
\t\tsol.first = _solutions[0].back().back().e;
"""
BALANCE_SOLUTION_NEW = """\t\tunsigned int start = 0;
\t\tunsigned int interiorBoundaries = (unsigned int)_solutions[start].size()-1;
\t\tsol.first = _solutions[0].back().e;
"""
BALANCE_DECLARED_OLD = "\tstd::vector< std::vector< std::vector< _Solution > > > _solutions;\n"
BALANCE_DECLARED_NEW = ("\tstd::vector< std::vector< _Solution > > _solutions;  // mpirecon: [start][boundaries]\n"
                        "\tunsigned int _end;  // mpirecon: where every range solved ends\n")
BALANCE_CHECKED_OLD = "\tEnergy _getSolution( const MergeFunctor &merge , unsigned int start , unsigned int end , unsigned int interiorBoundaries , Energy minEnergy )\n\t{\n"
BALANCE_CHECKED_NEW = BALANCE_CHECKED_OLD + "\t\tif( end!=_end ) MK_THROW( \"mpirecon: a range of the load balance that does not end at the last partition: \" , end , \" != \" , _end );\n"
BALANCE_ENTRY_OLD = "_solutions[start][end][interiorBoundaries]"  # its eight uses: each a range that ends at _end
BALANCE_ENTRY_NEW = "_solutions[start][interiorBoundaries]"
BALANCE_ENTRY_USES = 8
# the server's call of the load balance (PointPartition.inl, Partition::optimize): mpirecon's
# search by default, upstream's on request; either way a line in the server's log
BALANCE_CALL_OLD = "\tif( useMax ) _starts = _DynamicProgrammingPartition< MaxEnergy >::Partition( maxEnergy , maxMerge , (unsigned)_slabSizes.size() , (unsigned int)_starts.size() ).second;\n"
BALANCE_CALL_NEW = """\t// mpirecon (scripts/patch_poissonrecon.py): the same cuts by an exact search in bounded memory
\t// (MpireconBalance.inl); upstream's with MPIRECON_LOAD_BALANCE=upstream, for the tests
\tconst char *_mpireconSearch = getenv( "MPIRECON_LOAD_BALANCE" );
\tconst std::string _mpireconSearchName = _mpireconSearch ? std::string( _mpireconSearch ) : std::string( "exact" );
\tif( _mpireconSearchName!="exact" && _mpireconSearchName!="upstream" ) MK_THROW( "MPIRECON_LOAD_BALANCE must be exact or upstream, not " , _mpireconSearchName );
\tif( useMax && _mpireconSearchName=="exact" )
\t{
\t\tMpireconBalanceStats stats;
\t\t_starts = MpireconBalance::Cuts( _slabSizes , (unsigned int)_starts.size()+1 , stats );
\t\t// (mpirecon reads this line in the server's log)
\t\tstd::cout << "mpirecon: load balance (exact search): " << _slabSizes.size() << " partitions into " << _starts.size()+1 << " slabs, largest " << stats.largest << " points, " << stats.states << " states, " << stats.comparisons << " comparisons, " << stats.peakBytes << " B at most, " << stats.seconds << " s" << std::endl;
\t}
\telse if( useMax )
\t{
\t\tauto _mpireconStart = std::chrono::steady_clock::now();
\t\t_starts = _DynamicProgrammingPartition< MaxEnergy >::Partition( maxEnergy , maxMerge , (unsigned)_slabSizes.size() , (unsigned int)_starts.size() ).second;
\t\tstd::cout << "mpirecon: load balance (upstream's search): " << _slabSizes.size() << " partitions into " << _starts.size()+1 << " slabs, " << std::chrono::duration< double >( std::chrono::steady_clock::now()-_mpireconStart ).count() << " s" << std::endl;
\t}
"""
# mpirecon's search, inside namespace PointPartition (as PointPartition.inl is), before its use
BALANCE_INCLUDED_OLD = "///////////////\n// Partition //\n///////////////\n"
BALANCE_INCLUDED_NEW = BALANCE_INCLUDED_OLD + '#include "MpireconBalance.inl"  // mpirecon (scripts/patch_poissonrecon.py)\n'
BALANCE_HEADERS_OLD = '#include "PointExtent.h"\n'
BALANCE_HEADERS_NEW = BALANCE_HEADERS_OLD + "#include <algorithm>\n#include <chrono>\n#include <cstdint>\n#include <cstdlib>\n#include <fstream>\n#include <functional>\n#include <vector>\n"
BALANCE_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "poissonrecon",
                              "MpireconBalance.inl")
# the clients' partition phase (PointPartitionClientServer.inl): mpirecon's files
# (MpireconPartitionFiles.inl) unless MPIRECON_PARTITION_FILES=upstream
FILES_INCLUDED_OLD = "template< typename Real , unsigned int Dim , typename Factory >\nvoid _MergeSlabs("
FILES_INCLUDED_NEW = '#include "MpireconPartitionFiles.inl"  // mpirecon (scripts/patch_poissonrecon.py)\n\n' + FILES_INCLUDED_OLD
FILES_OPENED_OLD = "\tstd::vector< OutputPointStream * > outStreams( slabs );\n\tfor( unsigned int s=0 ; s<slabs ; s++ )\n"
FILES_OPENED_NEW = """\t// mpirecon (scripts/patch_poissonrecon.py): upstream's streams, every partition's file open
\t// at once, only when asked; else each file made with its first points
\tconst bool _mpireconUpstream = _MpireconUpstreamPartitionFiles();
\t_MpireconPartitionWriter< Factory > _mpireconWriter( dir , header , clientIndex , slabs , filesPerDir , factory , bufferSize );
\tstd::vector< OutputPointStream * > outStreams( _mpireconUpstream ? slabs : 0 );
\tfor( unsigned int s=0 ; s<outStreams.size() ; s++ )
"""
FILES_WRITTEN_OLD = "\t\t\toutStreams[slab]->write( v );\n"
FILES_WRITTEN_NEW = "\t\t\tif( _mpireconUpstream ) outStreams[slab]->write( v );\n\t\t\telse _mpireconWriter.write( slab , v );\n"
FILES_CLOSED_OLD = "\tfor( unsigned int i=0 ; i<slabs ; i++ ) delete outStreams[i];\n"
FILES_CLOSED_NEW = """\tfor( unsigned int i=0 ; i<outStreams.size() ; i++ ) delete outStreams[i];
\t_mpireconWriter.finish();
\t// (mpirecon reads this line in the clients' logs)
\tif( !_mpireconUpstream ) std::cout << "mpirecon: partitioned " << _mpireconWriter.points() << " points of connection " << clientIndex << " into " << _mpireconWriter.files() << " files of " << slabs << " partitions (" << _mpireconWriter.writes() << " writes, one file open at a time, at most " << _mpireconWriter.mostBuffered() << " B buffered)" << std::endl;
"""
HOLDERS_DECLARED_OLD = "\tpointSetInfo.pointsPerSlab.resize( clientPartitionInfo.slabs , 0 );\n"
HOLDERS_DECLARED_NEW = HOLDERS_DECLARED_OLD + "\tstd::vector< std::vector< unsigned int > > _mpireconHolders( clientPartitionInfo.slabs );  // mpirecon: the connections with points in each partition\n"
HOLDERS_MADE_OLD = "\t\tfor( unsigned int i=0 ; i<clientPartitionInfo.slabs ; i++ ) pointSetInfo.pointsPerSlab[i] += slabSizes[i];\n"
HOLDERS_MADE_NEW = HOLDERS_MADE_OLD + "\t\tfor( unsigned int i=0 ; i<clientPartitionInfo.slabs ; i++ ) if( slabSizes[i] ) _mpireconHolders[i].push_back( c );\n"
HOLDERS_SENT_OLD = "\t\tSocketStream( clientSockets[c] ).write( range );\n"
HOLDERS_SENT_NEW = HOLDERS_SENT_OLD + """\t\t// mpirecon: the connections with points in the range (in order), and each partition's points
\t\tstd::vector< unsigned int > _mpireconFrom;
\t\tfor( unsigned int s=range.first ; s<range.second ; s++ ) _mpireconFrom.insert( _mpireconFrom.end() , _mpireconHolders[s].begin() , _mpireconHolders[s].end() );
\t\tstd::sort( _mpireconFrom.begin() , _mpireconFrom.end() );
\t\t_mpireconFrom.erase( std::unique( _mpireconFrom.begin() , _mpireconFrom.end() ) , _mpireconFrom.end() );
\t\tstd::vector< size_t > _mpireconCounts( pointSetInfo.pointsPerSlab.begin()+range.first , pointSetInfo.pointsPerSlab.begin()+range.second );
\t\tSocketStream( clientSockets[c] ).write( _mpireconFrom );
\t\tSocketStream( clientSockets[c] ).write( _mpireconCounts );
"""
MERGE_CALLED_OLD = "\t\t_MergeSlabs< Real , Dim >( clientPartitionInfo.tempDir , clientPartitionInfo.outDir , clientPartitionInfo.outHeader , clientPartitionInfo.clientCount , slabRange , clientPartitionInfo.slabs , clientPartitionInfo.filesPerDir , factory , clientPartitionInfo.bufferSize );\n"
MERGE_CALLED_NEW = """\t\t// mpirecon (scripts/patch_poissonrecon.py): the connections with points there, each
\t\t// partition's points; upstream's merge of every connection's file only when asked
\t\tstd::vector< unsigned int > _mpireconFrom;
\t\tstd::vector< size_t > _mpireconCounts;
\t\tSocketStream( serverSockets[i] ).read( _mpireconFrom );
\t\tSocketStream( serverSockets[i] ).read( _mpireconCounts );
\t\tif( _MpireconUpstreamPartitionFiles() )
""" + "\t" + MERGE_CALLED_OLD + """\t\telse _MpireconMergeSlabs< Real , Dim >( clientPartitionInfo.tempDir , clientPartitionInfo.outDir , clientPartitionInfo.outHeader , _mpireconFrom , _mpireconCounts , slabRange , clientPartitionInfo.slabs , clientPartitionInfo.filesPerDir , factory , clientPartitionInfo.bufferSize );
"""
# the server's load balance input (PointPartitionClientServer.inl, its phase 3): the partitions'
# points plus mpirecon's weights (MpireconBalanceWeights.inl) where MPIRECON_BALANCE_WEIGHTS is set
WEIGHTS_INCLUDED_OLD = FILES_INCLUDED_OLD
WEIGHTS_INCLUDED_NEW = '#include "MpireconBalanceWeights.inl"  // mpirecon (scripts/patch_poissonrecon.py)\n\n' + WEIGHTS_INCLUDED_OLD
WEIGHTS_USED_OLD = "\tPointPartition::Partition pointPartition( (unsigned int)clientSockets.size() , pointSetInfo.pointsPerSlab );\n"
WEIGHTS_USED_NEW = "\t// mpirecon (scripts/patch_poissonrecon.py): balanced by points plus the run's weights, if any\n\tPointPartition::Partition pointPartition( (unsigned int)clientSockets.size() , _MpireconBalanceCounts( pointSetInfo.pointsPerSlab ) );\n"
WEIGHTS_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "poissonrecon",
                              "MpireconBalanceWeights.inl")
FILES_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "poissonrecon",
                            "MpireconPartitionFiles.inl")
# the merge (MergePlyClientServer.inl): each client writes its own slab's file
# (MpireconSlabFiles.inl) unless MPIRECON_SLAB_FILES=upstream
SLABS_INCLUDED_OLD = "template< typename Real , unsigned int Dim , typename Factory >\nvoid _RunServer\n"
SLABS_INCLUDED_NEW = '#include "MpireconSlabFiles.inl"  // mpirecon (scripts/patch_poissonrecon.py)\n\n' + SLABS_INCLUDED_OLD
SLABS_ASKED_OLD = '\tif( clientMergePlyInfo.verbose ) std::cout << "Got mesh info: " << profiler(true) << std::endl;\n'
SLABS_ASKED_NEW = SLABS_ASKED_OLD + "\t// mpirecon (scripts/patch_poissonrecon.py): separate slabs' files written by their clients\n\tconst bool _mpireconClientsWrite = clientMergePlyInfo.keepSeparate && _MpireconClientsWriteSlabs();\n"
SLABS_SENT_OLD = "\t\tclientStream.write( offsets[i] );\n"
SLABS_SENT_NEW = SLABS_SENT_OLD + """\t\t_MpireconSlabJob _mpireconJob;
\t\t_mpireconJob.write = _mpireconClientsWrite;
\t\tif( _mpireconClientsWrite )
\t\t{
\t\t\t_mpireconJob.out = out + std::string( "." ) + std::to_string(i) + std::string( ".ply" );
\t\t\t_mpireconJob.previous = i>0 ? InFile(i-1) : std::string();
\t\t\t_mpireconJob.next = i<sharedVertexCounts.size() ? InFile(i+1) : std::string();
\t\t\t_mpireconJob.before = i>0                         ? sharedVertexCounts[i-1] : 0;
\t\t\t_mpireconJob.after  = i<sharedVertexCounts.size() ? sharedVertexCounts[i  ] : 0;
\t\t\t_mpireconJob.vertices = vNum[i] , _mpireconJob.faces = fNum[i];
\t\t\t_mpireconJob.comments.push_back( std::string( "Shared: " ) + std::to_string( _mpireconJob.before ) + std::string( "|" ) + std::to_string( _mpireconJob.after ) );
\t\t\tstd::vector< std::string > _comments = commentFunctor( i );
\t\t\t_mpireconJob.comments.insert( _mpireconJob.comments.end() , _comments.begin() , _comments.end() );
\t\t}
\t\t_mpireconJob.send( clientStream );
"""
SLABS_DONE_OLD = "\t\tunsigned char done;\n\t\tSocketStream clientStream( clientSockets[i] );\n\t\tclientStream.read( done );\n\t}\n"
SLABS_DONE_NEW = SLABS_DONE_OLD + """\t// mpirecon: the clients have written the slabs' files (mpirecon reads this line)
\tsize_t _mpireconVertices = 0 , _mpireconFaces = 0;
\tfor( unsigned int i=0 ; i<vNum.size() ; i++ ) _mpireconVertices += vNum[i] , _mpireconFaces += fNum[i];
\tstd::cout << "mpirecon: slab files written by " << ( _mpireconClientsWrite ? "their clients" : "the server" ) << ": " << vNum.size() << " slabs, " << _mpireconVertices << " vertices, " << _mpireconFaces << " faces" << std::endl;
\tif( _mpireconClientsWrite ) return;
"""
SLABS_WRITTEN_OLD = "\t\tsocketStream.read( offset );\n"
SLABS_WRITTEN_NEW = SLABS_WRITTEN_OLD + """\t\t// mpirecon (scripts/patch_poissonrecon.py): the slab's file written here where the server asks
\t\t_MpireconSlabJob _mpireconJob;
\t\t_mpireconJob.receive( socketStream );
\t\tif( _mpireconJob.write ) _MpireconWriteSlabFile< Real >( factory , in , idxType , _mpireconJob , clientMergePlyInfo.bufferSize );
\t\telse
"""
# both programs' first line (PoissonReconClient.cpp, PoissonReconServer.cpp): 32-bit node
# indices, the deep tree nodes kept
INDICES_OLD = "#define BIG_DATA\n#include \"PreProcessor.h\"\n"
INDICES_NEW = ("// mpirecon (scripts/patch_poissonrecon.py): 32-bit node indices (BIG_DATA off), depths and\n"
               "// offsets still 32-bit, so trees deeper than 15 remain\n"
               "#define USE_DEEP_TREE_NODES\n#include \"PreProcessor.h\"\n")
# the client's second constraint pass, for its padding's points (PoissonRecon.client.inl)
PADDED_OLD = "\t// Add the FEM constraints for the points in the padding region\n\t{\n"
PADDED_NEW = ("\t// mpirecon (scripts/patch_poissonrecon.py): a slab without padding adds nothing here\n"
              "\t// (MPIRECON_PADDED_PASSES=always runs the passes anyway, for the tests)\n"
              "\tconst char *_mpireconPadded = getenv( \"MPIRECON_PADDED_PASSES\" );\n"
              "\tif( !_paddedSamples.size() && !( _mpireconPadded && !strcmp( _mpireconPadded , \"always\" ) ) )\n"
              "\t\tdelete _paddedNormalInfo , _paddedNormalInfo = NULL;\n"
              "\telse\n" + PADDED_OLD[PADDED_OLD.index("\t{"):])
# the FEM constraints of a field of coefficients (FEMTree.System.inl, _addFEMConstraints: the
# client's two passes, the server's coarse solve, ...): gathers only where a coefficient reaches
# when few nodes carry one (MPIRECON_CONSTRAINT_GATHER=everywhere: at every node, as upstream)
GATHER_HELPERS_OLD = ("template< unsigned int Dim , class Real >\n"
                      "template< typename T , unsigned int ... FEMSigs , unsigned int ... CSigs , unsigned int ... FEMDegrees , unsigned int ... CDegrees , unsigned int CDim , class Coefficients >\n"
                      "void FEMTree< Dim , Real >::_addFEMConstraints(")
GATHER_HELPERS_NEW = """// mpirecon (scripts/patch_poissonrecon.py): _addFEMConstraints gathers only at the nodes that a
// coefficient reaches where few nodes carry one (a slab's padding); MPIRECON_CONSTRAINT_GATHER=
// everywhere gathers at every node, as upstream, for the tests
inline bool _MpireconGatherWhereReached( void )
{
\tstatic const char *how = getenv( "MPIRECON_CONSTRAINT_GATHER" );
\tstatic const bool where = !( how && !strcmp( how , "everywhere" ) );
\treturn where;
}
// whether under one node in eight carries a coefficient (counting stops once that fails)
template< typename Carries >
inline bool _MpireconFewCarry( size_t nodes , Carries carries )
{
\tsize_t carried = 0;
\tfor( size_t i=0 ; i<nodes ; i++ ) if( carries( i ) && ++carried*8>=nodes ) return false;
\treturn true;
}
// a node (null: none there) marked as reached
template< typename Node >
inline void _MpireconMark( std::vector< std::atomic< unsigned char > > &reached , const Node *node )
{
\tif( !node ) return;
\tlong long idx = (long long)node->nodeData.nodeIndex;
\tif( idx>=0 && (size_t)idx<reached.size() ) reached[idx].store( 1 , std::memory_order_relaxed );
}

""" + GATHER_HELPERS_OLD
GATHER_MARKED_OLD = "\tstd::atomic< bool > hasCoarserCoefficients = true;\n"
GATHER_MARKED_NEW = GATHER_MARKED_OLD + """\t// mpirecon (scripts/patch_poissonrecon.py): where few nodes carry a coefficient, a node gathers
\t// only if one in its window does, and scatters only if it carries one itself: any other adds
\t// nothing, so the sums are the same, in the same order. A node is reached from each carrier
\t// through the carrier's window turned around (the gather's right radii to its left)
\tconst size_t _mpireconNodes = (size_t)_sNodesEnd( maxDepth );
\tconst auto _mpireconCarries = [&]( size_t i ){ return coefficients( _sNodes.treeNodes[i] )!=NULL; };
\tconst bool _mpireconSparse = _MpireconGatherWhereReached() && _MpireconFewCarry( _mpireconNodes , _mpireconCarries );
\t// each node of depths 0 to last for which carries( i ): itself and every node of its window
\t// turned around given to reach( node ), for the fine pass and the coarser one alike
\tauto _mpireconReachFrom = [&]( LocalDepth last , auto carries , auto reach )
\t{
\t\tfor( LocalDepth d=0 ; d<=last ; d++ )
\t\t{
\t\t\tstd::vector< ConstOneRingNeighborKey > keys( ThreadPool::NumThreads() );
\t\t\tfor( size_t t=0 ; t<keys.size() ; t++ ) keys[t].set( _localToGlobal( d ) );
\t\t\tThreadPool::ParallelFor( _sNodesBegin(d) , _sNodesEnd(d) , [&]( unsigned int thread , size_t i )
\t\t\t{
\t\t\t\tif( !carries( i ) ) return;
\t\t\t\ttypename FEMTreeNode::template ConstNeighbors< OverlapSizes > neighbors;
\t\t\t\tkeys[thread].getNeighbors( RightFEMCOverlapRadii() , LeftFEMCOverlapRadii() , _sNodes.treeNodes[i] , neighbors );
\t\t\t\tfor( unsigned int j=0 ; j<neighbors.neighbors.Size() ; j++ ) reach( neighbors.neighbors().data[j] );
\t\t\t\treach( _sNodes.treeNodes[i] );
\t\t\t}
\t\t\t);
\t\t}
\t};
\tstd::vector< std::atomic< unsigned char > > _mpireconReached( _mpireconSparse ? _mpireconNodes : 0 );
\tif( _mpireconSparse )
\t\t_mpireconReachFrom( maxDepth , _mpireconCarries ,
\t\t\t[&]( const FEMTreeNode *node ){ _MpireconMark( _mpireconReached , node ); } );
\tif( _mpireconSparse )  // the log says where it gathered (mpirecon's tests read this line)
\t{
\t\tsize_t reached = 0;
\t\tfor( size_t i=0 ; i<_mpireconNodes ; i++ ) reached += _mpireconReached[i].load( std::memory_order_relaxed );
\t\tstd::cout << "mpirecon: FEM constraints gathered at " << reached << " of " << _mpireconNodes << " nodes" << std::endl;
\t}
"""
GATHER_SKIPPED_OLD = "\t\t\tif( d<maxDepth ) constraints[i] += _constraints[i];\n"
GATHER_SKIPPED_NEW = GATHER_SKIPPED_OLD + "\t\t\tif( _mpireconReached.size() && !_mpireconReached[i].load( std::memory_order_relaxed ) ) return;  // mpirecon\n"
COARSER_MARKED_OLD = "\t\tfor( LocalDepth d=1 ; d<maxDepth ; d++ ) _upSample< D >( UIntPack< FEMSigs ... >() , F.tRestrictionProlongation() , d , ( ConstPointer(D) )_coefficients+_sNodesBegin(d-1) , _coefficients+_sNodesBegin(d) );\n"
COARSER_MARKED_NEW = COARSER_MARKED_OLD + """\t\t// mpirecon (scripts/patch_poissonrecon.py): likewise, only the children of the nodes whose
\t\t// window holds a non-zero coarser coefficient gather them; any other node's sum is of zeros
\t\t// alone, +0, and adds +0 as before
\t\tstd::vector< std::atomic< unsigned char > > _mpireconCoarser( _mpireconSparse ? _mpireconNodes : 0 );
\t\tif( _mpireconSparse )
\t\t\t_mpireconReachFrom( maxDepth-1 , [&]( size_t p ){ return !_IsZero( _coefficients[p] ); } ,
\t\t\t\t[&]( const FEMTreeNode *q ){ if( q && q->children ) for( int c=0 ; c<(1<<Dim) ; c++ ) _MpireconMark( _mpireconCoarser , q->children + c ); } );
"""
COARSER_SKIPPED_OLD = ("\t\t\t\t\tFEMTreeNode* node = _sNodes.treeNodes[i];\n"
                       "\t\t\t\t\tint start[Dim] , end[Dim];\n"
                       "\t\t\t\t\ttypename FEMTreeNode::template ConstNeighbors< OverlapSizes > neighbors;\n"
                       "\t\t\t\t\ttypename FEMTreeNode::template ConstNeighbors< OverlapSizes > pNeighbors;\n")
COARSER_SKIPPED_NEW = ("\t\t\t\t\tif( _mpireconCoarser.size() && !_mpireconCoarser[i].load( std::memory_order_relaxed ) ){ constraints[i] += T{} ; return; }  // mpirecon\n"
                       + COARSER_SKIPPED_OLD)
SLABS_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "poissonrecon",
                            "MpireconSlabFiles.inl")
INCLUDES_OLD = "#include <boost/asio.hpp>\n"
INCLUDES_NEW = ("#include <boost/asio.hpp>\n#include <poll.h>\n#include <sys/socket.h>\n"
                "#include <cerrno>\n#include <chrono>\n#include <cstdlib>\n")


def replace_once(path: str, old: str, new: str) -> None:
    replace_all(path, old, new, uses=1)


def replace_all(path: str, old: str, new: str, uses: int) -> None:
    """Every use of ``old``, which must be found exactly ``uses`` times."""
    with open(path) as fh:
        text = fh.read()
    found = text.count(old)
    if found != uses:
        sys.exit(f"patch_poissonrecon: {os.path.basename(path)}: expected {old.strip()!r} "
                 f"{'once' if uses == 1 else f'{uses} times'}, found it {found} times (a new "
                 "upstream version? see this script)")
    with open(path, "w") as fh:
        fh.write(text.replace(old, new))


def append(path: str, text: str) -> None:
    with open(path, "a") as fh:
        fh.write(text)


def main(src: str) -> None:
    replace_once(os.path.join(src, "MultiThreading.h"), THREADS_OLD, THREADS_NEW)
    replace_once(os.path.join(src, "PointPartitionClientServer.inl"), LIMIT_OLD, LIMIT_NEW)
    replace_once(os.path.join(src, "Socket.h"), INCLUDES_OLD, INCLUDES_NEW)
    replace_once(os.path.join(src, "Socket.inl"), ACCEPT_OLD, ACCEPT_NEW)
    replace_once(os.path.join(src, "Socket.inl"), CONNECT_OLD, CONNECT_NEW)
    append(os.path.join(src, "Socket.inl"), HANDSHAKE)
    replace_once(os.path.join(src, "PoissonRecon.client.inl"), TRIANGLES_OLD, TRIANGLES_NEW)
    replace_once(os.path.join(src, "PoissonRecon.client.inl"), PADDED_OLD, PADDED_NEW)
    system = os.path.join(src, "FEMTree.System.inl")
    for old, new in ((GATHER_HELPERS_OLD, GATHER_HELPERS_NEW), (GATHER_MARKED_OLD, GATHER_MARKED_NEW),
                     (GATHER_SKIPPED_OLD, GATHER_SKIPPED_NEW),
                     (COARSER_MARKED_OLD, COARSER_MARKED_NEW),
                     (COARSER_SKIPPED_OLD, COARSER_SKIPPED_NEW)):
        replace_once(system, old, new)
    for program in ("PoissonReconClient.cpp", "PoissonReconServer.cpp"):
        replace_once(os.path.join(src, program), INDICES_OLD, INDICES_NEW)
    server = os.path.join(src, "PoissonRecon.server.inl")
    for old, new in ((MAPS_DECLARED_OLD, MAPS_DECLARED_NEW), (MAP_MADE_OLD, MAP_MADE_NEW),
                     (MAPS_RENUMBERED_OLD, MAPS_RENUMBERED_NEW), (MAP_USED_OLD, MAP_USED_NEW),
                     (MAP_DONE_OLD, MAP_DONE_NEW)):
        replace_once(server, old, new)
    partition = os.path.join(src, "PointPartition.inl")
    for old, new in ((BALANCE_TABLE_OLD, BALANCE_TABLE_NEW),
                     (BALANCE_SOLUTION_OLD, BALANCE_SOLUTION_NEW),
                     (BALANCE_DECLARED_OLD, BALANCE_DECLARED_NEW),
                     (BALANCE_CHECKED_OLD, BALANCE_CHECKED_NEW)):
        replace_once(partition, old, new)
    replace_all(partition, BALANCE_ENTRY_OLD, BALANCE_ENTRY_NEW, BALANCE_ENTRY_USES)
    replace_once(partition, BALANCE_CALL_OLD, BALANCE_CALL_NEW)
    replace_once(partition, BALANCE_INCLUDED_OLD, BALANCE_INCLUDED_NEW)
    replace_once(os.path.join(src, "PointPartition.h"), BALANCE_HEADERS_OLD, BALANCE_HEADERS_NEW)
    partitioning = os.path.join(src, "PointPartitionClientServer.inl")
    for old, new in ((FILES_INCLUDED_OLD, FILES_INCLUDED_NEW), (FILES_OPENED_OLD, FILES_OPENED_NEW),
                     (FILES_WRITTEN_OLD, FILES_WRITTEN_NEW), (FILES_CLOSED_OLD, FILES_CLOSED_NEW),
                     (HOLDERS_DECLARED_OLD, HOLDERS_DECLARED_NEW),
                     (HOLDERS_MADE_OLD, HOLDERS_MADE_NEW), (HOLDERS_SENT_OLD, HOLDERS_SENT_NEW),
                     (MERGE_CALLED_OLD, MERGE_CALLED_NEW),
                     (WEIGHTS_INCLUDED_OLD, WEIGHTS_INCLUDED_NEW),
                     (WEIGHTS_USED_OLD, WEIGHTS_USED_NEW)):
        replace_once(partitioning, old, new)
    merge = os.path.join(src, "MergePlyClientServer.inl")
    for old, new in ((SLABS_INCLUDED_OLD, SLABS_INCLUDED_NEW), (SLABS_ASKED_OLD, SLABS_ASKED_NEW),
                     (SLABS_SENT_OLD, SLABS_SENT_NEW), (SLABS_DONE_OLD, SLABS_DONE_NEW),
                     (SLABS_WRITTEN_OLD, SLABS_WRITTEN_NEW)):
        replace_once(merge, old, new)
    for source in (BALANCE_SOURCE, FILES_SOURCE, SLABS_SOURCE, WEIGHTS_SOURCE):
        copy = os.path.join(src, os.path.basename(source))
        if os.path.exists(copy):
            sys.exit(f"patch_poissonrecon: {os.path.basename(source)} is already in the source "
                     "(patched twice?)")
        shutil.copyfile(source, copy)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
    print(PATCH_LEVEL, DESCRIPTION)
