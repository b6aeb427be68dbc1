// Build and run: gcc -O2 -o /tmp/cost bench/scripts/syscall-counter-cost.c && taskset -c 0 /tmp/cost
// (root, tracefs mounted). Used for docs/ci-gate.md.
// Cost of one system call with and without a per-thread counting perf event
// on raw_syscalls:sys_enter. Prints ns per getppid() call, both ways, 5 rounds.
#define _GNU_SOURCE
#include <linux/perf_event.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>
static double now(void){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec*1e9+t.tv_nsec;}
static double round_ns(int n){double a=now();for(int i=0;i<n;i++)syscall(SYS_getppid);return (now()-a)/n;}
int main(void){
  FILE*f=fopen("/sys/kernel/tracing/events/raw_syscalls/sys_enter/id","r");int id;if(!f||fscanf(f,"%d",&id)!=1){puts("no tracefs");return 1;}
  struct perf_event_attr a;memset(&a,0,sizeof a);a.type=PERF_TYPE_TRACEPOINT;a.size=sizeof a;a.config=id;
  int n=1000000;
  for(int r=0;r<5;r++){
    double off=round_ns(n);
    int fd=syscall(SYS_perf_event_open,&a,0,-1,-1,PERF_FLAG_FD_CLOEXEC);if(fd<0){perror("perf_event_open");return 1;}
    double on=round_ns(n);
    unsigned long long c=0;read(fd,&c,8);close(fd);
    printf("round %d: %.1f ns off, %.1f ns on (+%.1f ns), counted %llu\n",r,off,on,on-off,c);
  }
}
