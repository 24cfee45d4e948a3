/* plant_thread.c: one FMU instance's fmi2SetReal + fmi2DoStep + fmi2GetReal, run on a thread of its own.
 *
 * The lockstep HIL runs two CPython interpreters in one process: the host's (drive emulator,
 * service, protocol) and the one the plant FMU's binary embeds. On one core they evict each
 * other's code and data from the caches at every step. Here the FMU's calls run on a second
 * thread, which the kernel puts on another core: the host posts one step, may do other work (its
 * own, that does not need the plant), then spins until the step is done (a few microseconds at
 * 1 kHz, so a sleeping hand-off would cost more than the step), and the two interpreters keep
 * their caches. The calls and their order are exactly those of a synchronous host, one at a time
 * (FMI 2.0 allows an instance to be called from any thread as long as the calls do not overlap),
 * so results are bit-identical.
 *
 * The worker spins while steps keep coming and sleeps on a condition variable after
 * IDLE_SPIN_NS without one, so an idle plant costs no CPU. A step the worker has not taken up
 * within CLAIM_NS (it sleeps, or the machine is loaded and another process has its core) is taken
 * back and run in the caller's thread: a busy machine costs at most CLAIM_NS a step, never a
 * scheduler time slice. When more than a tenth of a window of WINDOW_STEPS steps had to be taken
 * back, the machine has no core to spare: the next BACK_OFF_STEPS steps run in the caller's thread
 * (the worker stops spinning and sleeps, leaving its core to whoever needs it), then the thread is
 * tried again. Python side: robot_hil/plant_thread.py.
 */
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdlib.h>
#include <time.h>

typedef int (*set_real_fn)(void *, const unsigned *, size_t, const double *);
typedef int (*do_step_fn)(void *, double, double, int);
typedef int (*get_real_fn)(void *, const unsigned *, size_t, double *);

enum { IDLE, STEP, BUSY, QUIT }; /* `request`: STEP posted by the host, BUSY once the worker took it */
enum { MAX_OUTPUTS = 64 };
enum { RAN_HERE = 1, WITH_WORKER = 2 };
#define IDLE_SPIN_NS 2000000L  /* the worker sleeps after 2 ms without a step */
#define CLAIM_NS 20000L        /* the host runs a step itself that the worker has not taken up within 20 us */
#define WAIT_SPIN_NS 1000000L  /* the host yields its core after 1 ms of waiting for a step the worker runs */
#define WINDOW_STEPS 256       /* steps over which the taken-back ones are counted */
#define BACK_OFF_STEPS 4096    /* steps in the caller's thread after a window with too many taken back */
#define WARNING 1              /* fmi2Warning: worse statuses end a step */

typedef struct {
    set_real_fn set_real;
    do_step_fn do_step;
    get_real_fn get_real;
    void *component;
    unsigned in_vr[2];
    unsigned out_vr[MAX_OUTPUTS];
    size_t n_out;
    /* one step's request and result, handed over through `request` and `done` */
    double in_val[2], t_s, dt_s;
    double out_val[MAX_OUTPUTS];
    int failed_call, status; /* which call (0 set, 1 step, 2 get) gave the status, if it is worse than a warning */
    unsigned long in_caller;  /* steps the host ran itself (taken back, or backing off) */
    unsigned window_steps, window_taken, back_off_left;
    int posted;                /* the step not waited for yet: 0 none, RAN_HERE, WITH_WORKER */
    struct timespec posted_at; /* when */
    _Atomic int request;
    _Atomic int done;
    _Atomic int sleeping;
    pthread_mutex_t lock;
    pthread_cond_t wake;
    pthread_t thread;
} PlantThread;

static long elapsed_ns(const struct timespec *since) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (now.tv_sec - since->tv_sec) * 1000000000L + (now.tv_nsec - since->tv_nsec);
}

static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ __volatile__("yield");
#endif
}

/* The next request: spin for IDLE_SPIN_NS, then sleep until a post wakes this thread, which then
 * spins again (a step it woke too late for was taken back; the next one comes soon). */
static int next_request(PlantThread *p) {
    for (;;) {
        struct timespec since;
        clock_gettime(CLOCK_MONOTONIC, &since);
        for (unsigned spins = 1;; spins++) {
            int r = atomic_load(&p->request);
            if (r != IDLE) return r;
            cpu_relax();
            if ((spins & 1023) == 0 && elapsed_ns(&since) > IDLE_SPIN_NS) break;
        }
        pthread_mutex_lock(&p->lock);
        atomic_store(&p->sleeping, 1); /* then read `request`: a host that missed this flag set `request` first */
        if (atomic_load(&p->request) == IDLE) pthread_cond_wait(&p->wake, &p->lock);
        atomic_store(&p->sleeping, 0);
        pthread_mutex_unlock(&p->lock);
    }
}

/* The three calls of the posted step, their result into the struct. */
static void run_step(PlantThread *p) {
    int s = p->set_real(p->component, p->in_vr, 2, p->in_val), call = 0;
    if (s <= WARNING) s = p->do_step(p->component, p->t_s, p->dt_s, 1), call = 1;
    if (s <= WARNING) s = p->get_real(p->component, p->out_vr, p->n_out, p->out_val), call = 2;
    p->status = s;
    p->failed_call = s <= WARNING ? -1 : call;
}

static void *worker(void *arg) {
    PlantThread *p = arg;
    int r;
    while ((r = next_request(p)) != QUIT) {
        int posted = STEP;
        if (r != STEP || !atomic_compare_exchange_strong(&p->request, &posted, BUSY)) continue; /* taken back */
        run_step(p);
        atomic_store(&p->request, IDLE);
        atomic_store_explicit(&p->done, 1, memory_order_release);
    }
    return NULL;
}

static void post(PlantThread *p, int request) {
    atomic_store(&p->request, request); /* then read `sleeping` (see next_request) */
    if (atomic_load(&p->sleeping)) {
        pthread_mutex_lock(&p->lock);
        pthread_cond_signal(&p->wake);
        pthread_mutex_unlock(&p->lock);
    }
}

/* Start the thread for `component`, given the FMU's own three functions; NULL if it cannot start. */
PlantThread *plant_thread_start(void *set_real, void *do_step, void *get_real, void *component, const unsigned *in_vr,
                                const unsigned *out_vr, size_t n_out) {
    if (n_out > MAX_OUTPUTS) return NULL;
    PlantThread *p = calloc(1, sizeof *p);
    if (p == NULL) return NULL;
    p->set_real = (set_real_fn)set_real;
    p->do_step = (do_step_fn)do_step;
    p->get_real = (get_real_fn)get_real;
    p->component = component;
    p->in_vr[0] = in_vr[0];
    p->in_vr[1] = in_vr[1];
    for (size_t i = 0; i < n_out; i++) p->out_vr[i] = out_vr[i];
    p->n_out = n_out;
    pthread_mutex_init(&p->lock, NULL);
    pthread_cond_init(&p->wake, NULL);
    if (pthread_create(&p->thread, NULL, worker, p) != 0) {
        pthread_mutex_destroy(&p->lock);
        pthread_cond_destroy(&p->wake);
        free(p);
        return NULL;
    }
    return p;
}

/* Wait for the posted step; run it here if the worker has not taken it up within CLAIM_NS of its
 * post. Returns 1 when it was taken back. */
static int await_step(PlantThread *p) {
    int claimable = 1, yielding = 0;
    for (unsigned spins = 0; !atomic_load_explicit(&p->done, memory_order_acquire); spins++) {
        if (yielding) sched_yield();
        else cpu_relax();
        if ((spins & 63) != 0) continue;
        long waited_ns = elapsed_ns(&p->posted_at);
        if (claimable && waited_ns > CLAIM_NS) {
            int posted = STEP;
            if (atomic_compare_exchange_strong(&p->request, &posted, IDLE)) { /* the worker never took it up */
                run_step(p);
                return 1;
            }
            claimable = 0; /* the worker is running it */
        }
        yielding = waited_ns > WAIT_SPIN_NS;
    }
    return 0;
}

/* Start one step (torques held from t_s for dt_s); the caller may do other work, then
 * plant_thread_wait. Backing off, the step runs here at once. Returns 0, or -1 when a step is posted already. */
int plant_thread_post(PlantThread *p, double tau_right, double tau_left, double t_s, double dt_s) {
    if (p->posted) return -1;
    p->in_val[0] = tau_right;
    p->in_val[1] = tau_left;
    p->t_s = t_s;
    p->dt_s = dt_s;
    if (p->back_off_left > 0) {
        p->back_off_left--;
        run_step(p);
        p->in_caller++;
        p->posted = RAN_HERE;
        return 0;
    }
    p->posted = WITH_WORKER;
    atomic_store_explicit(&p->done, 0, memory_order_relaxed);
    clock_gettime(CLOCK_MONOTONIC, &p->posted_at);
    post(p, STEP);
    return 0;
}

/* The posted step's result: -1 when every call was OK (or a warning), its outputs in `out` (n_out
 * values); else the failing call's index (0 set, 1 step, 2 get) with its status in *status, `out`
 * untouched. -2 when no step was posted. */
int plant_thread_wait(PlantThread *p, double *out, int *status) {
    if (!p->posted) return -2;
    if (p->posted == WITH_WORKER) {
        int taken = await_step(p);
        p->in_caller += (unsigned long)taken;
        p->window_taken += (unsigned)taken;
        if (++p->window_steps == WINDOW_STEPS) {
            if (p->window_taken * 10 > WINDOW_STEPS) p->back_off_left = BACK_OFF_STEPS;
            p->window_steps = p->window_taken = 0;
        }
    }
    p->posted = 0;
    *status = p->status;
    if (p->failed_call < 0)
        for (size_t i = 0; i < p->n_out; i++) out[i] = p->out_val[i];
    return p->failed_call;
}

/* Steps the host ran itself: taken back (the worker had not taken them up within CLAIM_NS) or backing off. */
unsigned long plant_thread_in_caller(const PlantThread *p) { return p->in_caller; }

/* Wait for a step still posted, end the thread and free it. */
void plant_thread_stop(PlantThread *p) {
    if (p == NULL) return;
    if (p->posted == WITH_WORKER) (void)await_step(p);
    post(p, QUIT);
    pthread_join(p->thread, NULL);
    pthread_mutex_destroy(&p->lock);
    pthread_cond_destroy(&p->wake);
    free(p);
}
