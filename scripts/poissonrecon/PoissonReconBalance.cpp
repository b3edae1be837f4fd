// mpirecon: the solver's load balance alone, on counts from a file, for the tests and
// benchmarks/balance_search_benchmark.py. Built by scripts/build_poissonrecon.sh from the
// patched source (the same PointPartition::Partition::optimize the server calls).
//
//     PoissonReconBalance COUNTS SLABS
//
// COUNTS: the partitions' point counts, whitespace-separated, in order. The search is
// mpirecon's; MPIRECON_LOAD_BALANCE=upstream runs upstream's. The last line is JSON: the
// cuts (where each slab but the first starts), the search's seconds, and this process's
// peak resident set before and after it (kB).
#define BIG_DATA
#include "PreProcessor.h"
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <sys/resource.h>
#include "PointPartition.h"

using namespace PoissonRecon;

static long PeakKB( void )
{
	struct rusage usage;
	getrusage( RUSAGE_SELF , &usage );
	return usage.ru_maxrss;
}

int main( int argc , char *argv[] )
{
	if( argc!=3 ){ std::cerr << "usage: " << argv[0] << " COUNTS SLABS" << std::endl; return 2; }
	std::ifstream in( argv[1] );
	if( !in ){ std::cerr << "cannot read " << argv[1] << std::endl; return 2; }
	std::vector< size_t > counts;
	for( unsigned long long c ; in >> c ; ) counts.push_back( (size_t)c );
	if( !in.eof() ){ std::cerr << argv[1] << ": not a list of counts" << std::endl; return 2; }
	long slabs = atol( argv[2] );
	if( slabs<1 || counts.empty() ){ std::cerr << "need at least one partition and one slab" << std::endl; return 2; }
	try
	{
		PointPartition::Partition partition( (unsigned int)slabs , counts );
		long before = PeakKB();
		auto t0 = std::chrono::steady_clock::now();
		partition.optimize( true );
		double seconds = std::chrono::duration< double >( std::chrono::steady_clock::now()-t0 ).count();
		long after = PeakKB();
		std::cout << "{\"cuts\": [";
		for( unsigned int i=1 ; i<partition.partitions() ; i++ ) std::cout << ( i>1 ? ", " : "" ) << partition.range(i).first;
		std::cout << "], \"seconds\": " << seconds << ", \"maxrss_before_kb\": " << before << ", \"maxrss_kb\": " << after << "}" << std::endl;
	}
	catch( const std::exception &e ){ std::cerr << e.what() << std::endl; return 1; }
	return 0;
}
