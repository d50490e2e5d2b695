/* The shared-memory page between the master's proxy (iso_proxy.c, loaded into the
 * co-simulation host) and one isolated FMU's server process (iso_server.c).
 *
 * One request at a time: the proxy writes the request, then increments `req`; the server
 * executes it, writes the status, then sets `done` = `req`. Each side spins a little on
 * the other's word, then sleeps on it (a futex on the shared page); the `*_sleeping` words
 * say when a wake-up call is needed, so a busy loop makes no system call at all.
 *
 * Two calls need no round trip: fmi2SetReal is kept in the page and applied by the server
 * before the next call (its status is reported by that call, `failed_op` naming it), and
 * after fmi2DoStep the server reads the outputs the last fmi2GetReal asked for, so the
 * master's next fmi2GetReal of the same references is a copy. One step of an isolated unit
 * is then one round trip.
 */
#ifndef ISO_CHANNEL_H
#define ISO_CHANNEL_H

#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>
#include <sched.h>
#include <time.h>

#define ISO_MAGIC 0x55564953u       /* "UVIS" */
#define ISO_VERSION 2u
#define ISO_TEXT 2048               /* each of the three strings of fmi2Instantiate */
#define ISO_MSG 32768               /* logged messages kept between two reads */

/* statuses the proxy returns beside FMI's (0..5): above fmi2Warning, so any master stops */
#define ISO_DIED 16                 /* the server process ended (crash, kill, exit) */
#define ISO_STOPPED 17              /* abandoned: timeout or a signal (the server killed) */
#define ISO_BROKEN 18               /* the page is not a channel (a bug) */
/* the stop reason of a call abandoned at the run's deadline: no signal's number */
#define ISO_TIMEOUT 0x100

enum iso_op {
    ISO_NONE, ISO_INSTANTIATE, ISO_SETUP, ISO_ENTER_INIT, ISO_EXIT_INIT, ISO_SET_REAL,
    ISO_GET_REAL, ISO_SET_INTEGER, ISO_SET_BOOLEAN, ISO_DO_STEP, ISO_RESET,
    ISO_TERMINATE, ISO_FREE, ISO_QUIT, ISO_N_OPS
};

typedef struct {
    uint32_t magic, version;
    _Atomic uint32_t req;               /* futex word: last request posted (proxy) */
    _Atomic uint32_t done;              /* futex word: last request completed (server) */
    _Atomic uint32_t server_sleeping;
    _Atomic uint32_t master_sleeping;
    int32_t op, status;                 /* the request and the status it returned */
    int32_t failed_op;                  /* the call that produced a status above warning */
    int32_t server_pid;
    int32_t flag;                       /* instantiate: loggingOn; setup: stopTimeDefined */
    int32_t pending_set;                /* a deferred fmi2SetReal waits in set_vr/set_real */
    int32_t prefetch_valid;             /* out_real holds the outputs after the last step */
    int32_t prefetch_status;
    int32_t ended;                      /* proxy: how the server ended (see iso_proxy.c) */
    int32_t end_code;                   /* its signal or exit code */
    int32_t stop_reason;                /* ISO_STOPPED: ISO_TIMEOUT, else the signal */
    int32_t ready;                      /* server: 1 once the FMU binary is loaded */
    double t, h;                        /* doStep: t, h; setup: start, stop */
    double deadline;                    /* proxy: this instance's own deadline (closing) */
    uint64_t n, n_set, n_out, cap;      /* values of the request, the deferred set, the
                                           prefetched outputs; capacity of each area */
    uint64_t msg_len, msg_count, msg_dropped;   /* bytes and records in msg; records
                                                   dropped for room since the last read */
    char text[3][ISO_TEXT];             /* instantiate's strings; server: its own error */
    char msg[ISO_MSG];                  /* records: int32 status, category\0, message\0 */
} iso_header;

/* the value areas after the header, each `cap` long */
typedef struct {
    uint32_t *vr, *set_vr, *out_vr;
    double *real, *set_real, *out_real;
    int32_t *ints;
} iso_areas;

static inline size_t iso_align(size_t n) { return (n + 63) & ~(size_t)63; }

static inline size_t iso_size(uint64_t cap)
{
    size_t c = (size_t)cap;
    return iso_align(sizeof(iso_header)) + 3 * iso_align(c * 4) + 3 * iso_align(c * 8)
           + iso_align(c * 4);
}

static inline iso_areas iso_areas_of(iso_header *h)
{
    iso_areas a;
    size_t c = (size_t)h->cap;
    char *p = (char *)h + iso_align(sizeof(iso_header));
    a.vr = (uint32_t *)p;       p += iso_align(c * 4);
    a.set_vr = (uint32_t *)p;   p += iso_align(c * 4);
    a.out_vr = (uint32_t *)p;   p += iso_align(c * 4);
    a.real = (double *)p;       p += iso_align(c * 8);
    a.set_real = (double *)p;   p += iso_align(c * 8);
    a.out_real = (double *)p;   p += iso_align(c * 8);
    a.ints = (int32_t *)p;
    return a;
}

/* The wait both sides do for the other's word: spin yielding the CPU (sched_yield: a peer
 * on the same core runs, one on another core answers within a microsecond) for up to
 * ISO_SPIN_S wall seconds, then the caller sleeps on the futex. Spinning without yielding
 * was measured 5-10x slower on a loaded 2-core host (the spinner holds the core its peer
 * was placed on). */
#define ISO_SPIN_S 50e-6

static inline double iso_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/* spin until *word != not (1) or ISO_SPIN_S has passed (0) */
static inline int iso_spin_while(_Atomic uint32_t *word, uint32_t not)
{
    double t0 = 0.0;
    for (unsigned i = 0;; i++) {
        if (atomic_load_explicit(word, memory_order_acquire) != not)
            return 1;
        sched_yield();
        if ((i & 7) == 0) {
            double t = iso_now();
            if (i == 0)
                t0 = t;
            else if (t - t0 > ISO_SPIN_S)
                return 0;
        }
    }
}

#endif
