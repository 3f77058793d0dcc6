/* fp32 FMA peak and clock of this CPU, per thread, with 1..T threads running at once.
 *
 *   gcc -O2 -mavx2 -mfma -pthread benchmarks/fma_peak.c -o /tmp/fma_peak && /tmp/fma_peak 2
 *
 * (benchmarks/fma_peak.py compiles and runs it.) For each thread count T it starts T threads,
 * each pinned to CPU t, which time together:
 *   - a chain of dependent integer adds (1 cycle each on every x86 since the Pentium): the clock
 *     the thread ran at, in GHz of its own CPU time;
 *   - 12 independent chains of 256-bit FMAs (8 fp32 lanes × 2 FLOP each): FLOP per second of its
 *     own CPU time, and FLOP per cycle (32 = two FMA pipes, the Zen 3 / Haswell-and-later peak).
 * CPU time (CLOCK_THREAD_CPUTIME_ID), not wall time: the machine is shared, and what the other
 * processes take is then left out, except what they take from the same core's execution units
 * (an SMT sibling running FMAs lowers FLOP per cycle: that is what the T = 2 line shows).
 * Prints one line per thread: T t GHz GFLOP/s FLOP/cycle.
 */
#define _GNU_SOURCE
#include <immintrin.h>
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

static double cpu_seconds(void) {
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

typedef struct {
    int cpu;
    long reps;
    double ghz, gflops;
    pthread_barrier_t *barrier;
} job_t;

static double clock_ghz(long n) {
    long x = 0;
    double t = cpu_seconds();
    for (long i = 0; i < n; i++) {
        /* 8 dependent adds per iteration; the loop counter runs beside them on another port */
        __asm__ volatile("add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
                         "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0" : "+r"(x));
    }
    t = cpu_seconds() - t;
    return 8.0 * n / t / 1e9;
}

static double fma_gflops(long n) {
    __m256 a = _mm256_set1_ps(0.999999f), b = _mm256_set1_ps(1e-7f);
    /* distinct starting values, or the compiler merges the identical chains into one */
    __m256 c0 = _mm256_set1_ps(0.f), c1 = _mm256_set1_ps(1.f), c2 = _mm256_set1_ps(2.f);
    __m256 c3 = _mm256_set1_ps(3.f), c4 = _mm256_set1_ps(4.f), c5 = _mm256_set1_ps(5.f);
    __m256 c6 = _mm256_set1_ps(6.f), c7 = _mm256_set1_ps(7.f), c8 = _mm256_set1_ps(8.f);
    __m256 c9 = _mm256_set1_ps(9.f), c10 = _mm256_set1_ps(10.f), c11 = _mm256_set1_ps(11.f);
    double t = cpu_seconds();
    for (long i = 0; i < n; i++) {
        c0 = _mm256_fmadd_ps(a, c0, b); c1 = _mm256_fmadd_ps(a, c1, b);
        c2 = _mm256_fmadd_ps(a, c2, b); c3 = _mm256_fmadd_ps(a, c3, b);
        c4 = _mm256_fmadd_ps(a, c4, b); c5 = _mm256_fmadd_ps(a, c5, b);
        c6 = _mm256_fmadd_ps(a, c6, b); c7 = _mm256_fmadd_ps(a, c7, b);
        c8 = _mm256_fmadd_ps(a, c8, b); c9 = _mm256_fmadd_ps(a, c9, b);
        c10 = _mm256_fmadd_ps(a, c10, b); c11 = _mm256_fmadd_ps(a, c11, b);
    }
    t = cpu_seconds() - t;
    __m256 s = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(c0, c1), _mm256_add_ps(c2, c3)),
                             _mm256_add_ps(_mm256_add_ps(c4, c5), _mm256_add_ps(c6, c7)));
    s = _mm256_add_ps(s, _mm256_add_ps(_mm256_add_ps(c8, c9), _mm256_add_ps(c10, c11)));
    float out[8];
    _mm256_storeu_ps(out, s);
    if (out[0] == 12345.f) printf("unlikely\n");   /* keeps the chains alive */
    return 12.0 * 16.0 * n / t / 1e9;
}

static void *run(void *arg) {
    job_t *j = arg;
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(j->cpu, &set);
    pthread_setaffinity_np(pthread_self(), sizeof set, &set);   /* best effort */
    pthread_barrier_wait(j->barrier);
    j->ghz = clock_ghz(j->reps);
    j->gflops = fma_gflops(j->reps);
    j->ghz = (j->ghz + clock_ghz(j->reps)) / 2;   /* the clock on both sides of the FMA run */
    return NULL;
}

int main(int argc, char **argv) {
    int max_threads = argc > 1 ? atoi(argv[1]) : 2;
    long reps = argc > 2 ? atol(argv[2]) : 100000000L;
    int ncpu = (int)sysconf(_SC_NPROCESSORS_ONLN);
    for (int T = 1; T <= max_threads; T++) {
        pthread_t th[64];
        job_t jobs[64];
        pthread_barrier_t barrier;
        pthread_barrier_init(&barrier, NULL, T);
        for (int t = 0; t < T; t++) {
            jobs[t] = (job_t){.cpu = t % ncpu, .reps = reps, .barrier = &barrier};
            pthread_create(&th[t], NULL, run, &jobs[t]);
        }
        for (int t = 0; t < T; t++) pthread_join(th[t], NULL);
        pthread_barrier_destroy(&barrier);
        for (int t = 0; t < T; t++)
            printf("%d %d %.3f %.2f %.2f\n", T, t, jobs[t].ghz, jobs[t].gflops, jobs[t].gflops / jobs[t].ghz);
    }
    return 0;
}
