# ruff: noqa: E501 - the C++ inserted into the solver keeps its own line lengths
"""Four changes that mpirecon makes to PoissonRecon's source before building its distributed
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

    python scripts/patch_poissonrecon.py PoissonRecon/Src
"""

from __future__ import annotations

import os
import sys

# written beside the programs (build/poissonrecon/MPIRECON_PATCH); mpirecon's
# poissonrecon/programs.PATCH_LEVEL names the level it needs
PATCH_LEVEL = "2"
DESCRIPTION = ("threads from OMP_NUM_THREADS, open-file limit never lowered, port handshake, "
               "triangles")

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
INCLUDES_OLD = "#include <boost/asio.hpp>\n"
INCLUDES_NEW = ("#include <boost/asio.hpp>\n#include <poll.h>\n#include <sys/socket.h>\n"
                "#include <cerrno>\n#include <chrono>\n#include <cstdlib>\n")


def replace_once(path: str, old: str, new: str) -> None:
    with open(path) as fh:
        text = fh.read()
    found = text.count(old)
    if found != 1:
        sys.exit(f"patch_poissonrecon: {os.path.basename(path)}: expected {old.strip()!r} "
                 f"once, found it {found} times (a new upstream version? see this script)")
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


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
    print(PATCH_LEVEL, DESCRIPTION)
