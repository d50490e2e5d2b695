/* iso_proxy: the host side of an isolated FMU (orchestrator/isolation.py).
 *
 * iso_set_real, iso_get_real and iso_do_step have the signatures of fmi2SetReal,
 * fmi2GetReal and fmi2DoStep, the "component" being the channel's page (iso_channel.h):
 * the master's compiled loop calls them by address like any FMU's functions. Each call is
 * forwarded to the server process and waited for: a short spin, then a sleep on the page's
 * futex, waking every few milliseconds to see whether the server still runs, whether a
 * signal came (the pipe Python's signal.set_wakeup_fd writes to, iso_watch) and whether
 * the run's deadline passed (iso_set_deadline). A server that ended returns ISO_DIED; a
 * call still running at the deadline, or ISO_GRACE_S after SIGINT/SIGTERM/SIGHUP, kills
 * the server and returns ISO_STOPPED. Both are above fmi2Warning: the master stops there
 * and the host reads what happened (iso_ended).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <linux/futex.h>
#include <poll.h>
#include <signal.h>
#include <string.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <sched.h>
#include <time.h>
#include <unistd.h>

#include "iso_channel.h"

#define EXPORT __attribute__((visibility("default")))
/* after the spin (iso_channel.h: iso_spin_while), how often the host wakes from its
 * sleep on the futex to watch the server, the signals and the deadline */
#define NAP_NS (5 * 1000 * 1000)
/* a call may finish this long after a signal before its server is killed */
#define ISO_GRACE_S 0.5

static int wakeup_fd = -1;
static double deadline;         /* CLOCK_MONOTONIC seconds (Python's time.monotonic), 0 none */
static int signal_seen;
static double abort_at;


EXPORT void iso_watch(int fd)
{
    wakeup_fd = fd;
    signal_seen = 0;
    abort_at = 0.0;
}

EXPORT void iso_set_deadline(double t) { deadline = t; }

/* a deadline of one instance's calls alone (its close), beside the run's */
EXPORT void iso_set_page_deadline(void *page, double t) { ((iso_header *)page)->deadline = t; }

EXPORT size_t iso_size_for(uint64_t cap) { return iso_size(cap); }

EXPORT void iso_init(void *page, uint64_t cap)
{
    iso_header *h = page;
    memset(h, 0, sizeof *h);
    h->magic = ISO_MAGIC;
    h->version = ISO_VERSION;
    h->cap = cap;
}

EXPORT void iso_attach(void *page, int pid) { ((iso_header *)page)->server_pid = pid; }

/* how the server ended: 0 running, else CLD_EXITED/CLD_KILLED/CLD_DUMPED (code: its exit
 * code or signal), or -1 killed here (code: the stop reason, ISO_TIMEOUT or the signal) */
EXPORT int iso_ended(void *page, int *code)
{
    iso_header *h = page;
    *code = h->end_code;
    return h->ended;
}

EXPORT int iso_failed_op(void *page) { return ((iso_header *)page)->failed_op; }

static int died(iso_header *h)
{
    siginfo_t si;
    memset(&si, 0, sizeof si);
    if (waitid(P_PID, (id_t)h->server_pid, &si, WEXITED | WNOHANG | WNOWAIT) < 0) {
        if (errno == ECHILD) {          /* already reaped by someone: gone all the same */
            h->ended = CLD_EXITED;
            h->end_code = -1;
            return 1;
        }
        return 0;
    }
    if (si.si_pid != h->server_pid)
        return 0;
    h->ended = si.si_code;
    h->end_code = si.si_status;
    return 1;
}

static int stop(iso_header *h, int reason)
{
    kill(h->server_pid, SIGKILL);
    h->ended = -1;
    h->end_code = reason;
    h->stop_reason = reason;
    return ISO_STOPPED;
}

/* 0: keep waiting, else the status to return */
static int watch(iso_header *h)
{
    if (died(h))
        return ISO_DIED;
    if (wakeup_fd >= 0) {
        struct pollfd p = {wakeup_fd, POLLIN, 0};
        if (poll(&p, 1, 0) > 0 && (p.revents & POLLIN)) {
            unsigned char buf[64];
            ssize_t k = read(wakeup_fd, buf, sizeof buf);
            for (ssize_t i = 0; i < k; i++)
                if (!signal_seen && (buf[i] == SIGINT || buf[i] == SIGTERM || buf[i] == SIGHUP)) {
                    signal_seen = buf[i];
                    abort_at = iso_now() + ISO_GRACE_S;
                }
        }
    }
    double t = iso_now();
    if ((deadline > 0.0 && t > deadline) || (h->deadline > 0.0 && t > h->deadline))
        return stop(h, ISO_TIMEOUT);
    if (signal_seen && t > abort_at)
        return stop(h, signal_seen);
    return 0;
}

static int call(iso_header *h, int op)
{
    if (h->magic != ISO_MAGIC)
        return ISO_BROKEN;
    if (h->ended)
        return ISO_DIED;
    uint32_t seq = atomic_load_explicit(&h->req, memory_order_relaxed) + 1;
    h->op = op;
    /* outputs prefetched after a step belong to that step: any other request may change
     * them (setup, initialisation, reset, an Integer or Boolean set) or, a read of other
     * references, retarget them; the empty request only flushes a deferred fmi2SetReal,
     * which cleared them itself. A step sets them again. */
    if (op != ISO_NONE)
        h->prefetch_valid = 0;
    atomic_store_explicit(&h->req, seq, memory_order_seq_cst);
    if (atomic_load(&h->server_sleeping))
        syscall(SYS_futex, &h->req, FUTEX_WAKE, 1, NULL, NULL, 0);
    if (iso_spin_while(&h->done, seq - 1))
        return h->status;
    for (;;) {
        atomic_store(&h->master_sleeping, 1);
        if (atomic_load(&h->done) != seq) {
            struct timespec ts = {0, NAP_NS};
            syscall(SYS_futex, &h->done, FUTEX_WAIT, seq - 1, &ts, NULL, 0);
        }
        atomic_store(&h->master_sleeping, 0);
        if (atomic_load_explicit(&h->done, memory_order_acquire) == seq)
            return h->status;
        int w = watch(h);
        if (w)
            return w;
    }
}

/* a deferred fmi2SetReal still waiting is sent now (by an empty request) */
static int flush(iso_header *h)
{
    return h->pending_set ? call(h, ISO_NONE) : 0;
}

EXPORT int iso_call(void *page, int op) { return call(page, op); }

EXPORT int iso_set_real(void *page, const uint32_t *vr, size_t n, const double *v)
{
    iso_header *h = page;
    if (h->magic != ISO_MAGIC || n > h->cap)
        return ISO_BROKEN;
    if (h->ended)
        return ISO_DIED;
    int s = flush(h);
    if (s > 1)
        return s;
    iso_areas a = iso_areas_of(h);
    memcpy(a.set_vr, vr, n * sizeof *vr);
    memcpy(a.set_real, v, n * sizeof *v);
    h->n_set = n;
    h->prefetch_valid = 0;
    h->pending_set = 1;
    return s;
}

EXPORT int iso_get_real(void *page, const uint32_t *vr, size_t n, double *v)
{
    iso_header *h = page;
    if (h->magic != ISO_MAGIC || n > h->cap)
        return ISO_BROKEN;
    iso_areas a = iso_areas_of(h);
    if (h->prefetch_valid && !h->pending_set && n == h->n_out &&
        !memcmp(vr, a.out_vr, n * sizeof *vr)) {
        memcpy(v, a.out_real, n * sizeof *v);
        return h->prefetch_status;
    }
    memcpy(a.vr, vr, n * sizeof *vr);
    h->n = n;
    int s = call(h, ISO_GET_REAL);
    if (s <= 1)
        memcpy(v, a.real, n * sizeof *v);
    return s;
}

EXPORT int iso_do_step(void *page, double t, double step, int no_set_prior)
{
    iso_header *h = page;
    (void)no_set_prior;             /* the server always passes fmi2True: no rollback */
    h->t = t;
    h->h = step;
    return call(h, ISO_DO_STEP);
}

/* Integer and Boolean values set (both C ints in FMI 2.0): op ISO_SET_INTEGER or
 * ISO_SET_BOOLEAN */
EXPORT int iso_ints(void *page, int op, const uint32_t *vr, size_t n, const int32_t *v)
{
    iso_header *h = page;
    if (h->magic != ISO_MAGIC || n > h->cap)
        return ISO_BROKEN;
    iso_areas a = iso_areas_of(h);
    memcpy(a.vr, vr, n * sizeof *vr);
    memcpy(a.ints, v, n * sizeof *v);
    h->n = n;
    return call(h, op);
}

EXPORT int iso_instantiate(void *page, const char *name, const char *guid,
                           const char *resources, int logging_on)
{
    iso_header *h = page;
    const char *s[3] = {name, guid, resources};
    for (int i = 0; i < 3; i++) {
        if (strlen(s[i]) >= ISO_TEXT)
            return ISO_BROKEN;
        strcpy(h->text[i], s[i]);
    }
    h->flag = logging_on;
    return call(h, ISO_INSTANTIATE);
}

EXPORT int iso_setup(void *page, double start, int stop_defined, double stop_time)
{
    iso_header *h = page;
    h->t = start;
    h->flag = stop_defined;
    h->h = stop_time;
    return call(h, ISO_SETUP);
}

/* the messages logged since the last take, copied to out (records of iso_channel.h);
 * the bytes copied (0 if they do not fit: call again with more room) */
EXPORT size_t iso_take_messages(void *page, char *out, size_t size, uint64_t *dropped)
{
    iso_header *h = page;
    size_t n = (size_t)h->msg_len;
    if (n > size)
        return 0;
    memcpy(out, h->msg, n);
    *dropped = h->msg_dropped;
    h->msg_len = 0;
    h->msg_count = 0;
    h->msg_dropped = 0;
    return n;
}
