/* An FMI 2.0 co-simulation host in C that holds the FMU's binary to the standard.
 *
 * usage: c_host BINARY GUID RESOURCE_URI CHECK [ARGS...]
 *
 * Every check prints "PASS" on success and exits 0, or prints "FAIL: reason" and exits 1; a
 * crash of the binary is a signal exit. The value references are the plant's (fmu_plant.interface):
 * inputs tau_right = 0, tau_left = 1; outputs 2..12; parameters m = 13, I = 14; dist_seed = 27.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

enum { VR_TAU_RIGHT = 0, VR_TAU_LEFT = 1, VR_X = 2, VR_OUT_FIRST = 2, N_OUT = 11, VR_M = 13, VR_I = 14, VR_DIST_SEED = 27 };
static const fmi2ValueReference IN_VRS[2] = {VR_TAU_RIGHT, VR_TAU_LEFT};
static const fmi2ValueReference OUT_VRS[N_OUT] = {2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12};

/* ---- the FMU's functions ------------------------------------------------------------------------ */

typedef struct {
    void *lib;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2DoStepTYPE *do_step;
    fmi2CancelStepTYPE *cancel_step;
    fmi2GetStatusTYPE *get_status;
    fmi2GetBooleanStatusTYPE *get_boolean_status;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *state_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
    fmi2SetDebugLoggingTYPE *set_debug_logging;
} Fmu;

static Fmu load(const char *path) {
    Fmu f;
    f.lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (f.lib == NULL) {
        printf("FAIL: dlopen: %s\n", dlerror());
        exit(2);
    }
#define SYM(field, name)                                          \
    if ((f.field = dlsym(f.lib, name)) == NULL) {                  \
        printf("FAIL: missing symbol %s\n", name);                 \
        exit(3);                                                   \
    }
    SYM(instantiate, "fmi2Instantiate")
    SYM(free_instance, "fmi2FreeInstance")
    SYM(setup, "fmi2SetupExperiment")
    SYM(enter_init, "fmi2EnterInitializationMode")
    SYM(exit_init, "fmi2ExitInitializationMode")
    SYM(terminate, "fmi2Terminate")
    SYM(reset, "fmi2Reset")
    SYM(set_real, "fmi2SetReal")
    SYM(get_real, "fmi2GetReal")
    SYM(set_integer, "fmi2SetInteger")
    SYM(do_step, "fmi2DoStep")
    SYM(cancel_step, "fmi2CancelStep")
    SYM(get_status, "fmi2GetStatus")
    SYM(get_boolean_status, "fmi2GetBooleanStatus")
    SYM(get_state, "fmi2GetFMUstate")
    SYM(set_state, "fmi2SetFMUstate")
    SYM(free_state, "fmi2FreeFMUstate")
    SYM(state_size, "fmi2SerializedFMUstateSize")
    SYM(serialize, "fmi2SerializeFMUstate")
    SYM(deserialize, "fmi2DeSerializeFMUstate")
    SYM(set_debug_logging, "fmi2SetDebugLogging")
#undef SYM
    return f;
}

/* ---- the logger: records every call -------------------------------------------------------------- */

static const char *const DECLARED[] = {"logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"};
static pthread_mutex_t log_lock = PTHREAD_MUTEX_INITIALIZER;
static int log_calls, log_null_category, log_undeclared;
static char log_last[4096], log_undeclared_name[256], log_last_category[256];
static int log_last_status = -1;
/* The statuses of the messages logged since log_mark(): none if log_calls == log_marked. */
static int log_marked, log_min_status, log_max_status;
static int quiet;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    char buf[4096];
    va_list ap;
    va_start(ap, message);
    vsnprintf(buf, sizeof buf, message, ap);
    va_end(ap);
    pthread_mutex_lock(&log_lock);
    log_calls++;
    if (category == NULL) log_null_category++;
    else {
        int ok = 0;
        for (size_t i = 0; i < sizeof DECLARED / sizeof *DECLARED; i++) ok |= strcmp(category, DECLARED[i]) == 0;
        if (!ok) {
            log_undeclared++;
            snprintf(log_undeclared_name, sizeof log_undeclared_name, "%s", category);
        }
    }
    snprintf(log_last, sizeof log_last, "%s", buf);
    snprintf(log_last_category, sizeof log_last_category, "%s", category ? category : "(null)");
    log_last_status = (int)status;
    if (log_calls == log_marked + 1 || (int)status < log_min_status) log_min_status = (int)status;
    if (log_calls == log_marked + 1 || (int)status > log_max_status) log_max_status = (int)status;
    pthread_mutex_unlock(&log_lock);
    if (!quiet) fprintf(stderr, "[%s %d %s] %s\n", name ? name : "(null)", status, category ? category : "(null)", buf);
}

static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

static void log_mark(void) {
    pthread_mutex_lock(&log_lock);
    log_marked = log_calls;
    pthread_mutex_unlock(&log_lock);
}

/* Messages logged since log_mark(); each one's status must be `status` (that of the call). */
static int logged_since_mark(void) { return log_calls - log_marked; }
static int logged_only(fmi2Status status) {
    return logged_since_mark() == 0 || (log_min_status == (int)status && log_max_status == (int)status);
}

/* ---- helpers ------------------------------------------------------------------------------------ */

static const char *g_guid, *g_uri;
static Fmu g;

#define FAIL(...)                     \
    do {                              \
        printf("FAIL: " __VA_ARGS__); \
        printf("\n");                 \
        exit(1);                      \
    } while (0)
#define EXPECT(cond, ...) \
    if (!(cond)) FAIL(__VA_ARGS__)

static fmi2Component instantiate_on(const Fmu *f, const char *name, int logging) {
    fmi2Component c = f->instantiate(name, fmi2CoSimulation, g_guid, g_uri, &CALLBACKS, fmi2False, logging);
    EXPECT(c != NULL, "fmi2Instantiate(%s) returned NULL", name);
    return c;
}

static fmi2Component started_on(const Fmu *f, const char *name, int logging) {
    fmi2Component c = instantiate_on(f, name, logging);
    EXPECT(f->setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK, "fmi2SetupExperiment");
    EXPECT(f->enter_init(c) == fmi2OK, "fmi2EnterInitializationMode");
    EXPECT(f->exit_init(c) == fmi2OK, "fmi2ExitInitializationMode");
    return c;
}
#define started(name) started_on(&g, name, 0)

static fmi2Status step_on(const Fmu *f, fmi2Component c, double t, double dt, double tau_r, double tau_l) {
    double tau[2] = {tau_r, tau_l};
    fmi2Status s = f->set_real(c, IN_VRS, 2, tau);
    if (s != fmi2OK) return s;
    return f->do_step(c, t, dt, fmi2True);
}
#define step(c, t, dt, r, l) step_on(&g, c, t, dt, r, l)

static void outputs_on(const Fmu *f, fmi2Component c, double out[N_OUT]) {
    EXPECT(f->get_real(c, OUT_VRS, N_OUT, out) == fmi2OK, "fmi2GetReal of the outputs");
}
#define outputs(c, out) outputs_on(&g, c, out)

static void print_outputs(const double out[N_OUT]) {
    for (int i = 0; i < N_OUT; i++) printf("%.17g\n", out[i]);
}

static long rss_kb(void) {
    FILE *f = fopen("/proc/self/statm", "r");
    long pages = 0, resident = 0;
    if (f) {
        if (fscanf(f, "%ld %ld", &pages, &resident) != 2) resident = 0;
        fclose(f);
    }
    return resident * (sysconf(_SC_PAGESIZE) / 1024);
}

/* Steps 1 ms with constant torques; 0 when every step was OK. */
static int run_steps(const Fmu *f, fmi2Component c, int n, double tau_r, double tau_l) {
    for (int k = 0; k < n; k++)
        if (step_on(f, c, k * 1e-3, 1e-3, tau_r, tau_l) != fmi2OK) return 1;
    return 0;
}

/* This binary's serialized header (fmu_plant/native): 8 magic, 4 version, 4 mode, 8 time, 8 length;
 * the slave's bytes follow. 0 for pythonfmu's binary, whose serialized state is the slave's bytes. */
static size_t header_size(const fmi2Byte *data, size_t size) {
    return size >= 32 && memcmp(data, "FMI2PyS", 8) == 0 ? 32 : 0;
}

/* A good serialized state after 50 steps: *size bytes, malloc'd. */
static fmi2Byte *serialized_state(fmi2Component c, size_t *size) {
    fmi2FMUstate s = NULL;
    EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate");
    EXPECT(g.state_size(c, s, size) == fmi2OK, "fmi2SerializedFMUstateSize");
    fmi2Byte *data = malloc(*size);
    EXPECT(g.serialize(c, s, data, *size) == fmi2OK, "fmi2SerializeFMUstate");
    g.free_state(c, &s);
    return data;
}

/* ---- checks ---------------------------------------------------------------------------------------- */

/* Steps STEPS x 1 ms at (TAU_R, TAU_L) and prints the outputs (the bit-identity tests). */
static int check_run(int argc, char **argv) {
    EXPECT(argc >= 3, "run STEPS TAU_R TAU_L");
    fmi2Component c = started("run");
    EXPECT(run_steps(&g, c, atoi(argv[0]), atof(argv[1]), atof(argv[2])) == 0, "a step was not OK");
    double out[N_OUT];
    outputs(c, out);
    printf("PASS\n");
    print_outputs(out);
    EXPECT(g.terminate(c) == fmi2OK, "fmi2Terminate");
    g.free_instance(c);
    return 0;
}

/* 1: any valid file URI instantiates; an unusable one gives NULL and a logged reason. */
static int check_uri_ok(int argc, char **argv) {
    return check_run(argc, argv);
}

static int check_uri_rejected(void) {
    int before = log_calls;
    fmi2Component c = g.instantiate("bad-uri", fmi2CoSimulation, g_guid, g_uri, &CALLBACKS, fmi2False, fmi2False);
    EXPECT(c == NULL, "fmi2Instantiate accepted the unusable URI %s", g_uri);
    EXPECT(log_calls > before, "no reason was logged for the unusable URI");
    printf("PASS\n");
    return 0;
}

/* 2: fmi2FreeFMUstate sets *FMUstate to NULL. */
static int check_free_state(void) {
    fmi2Component c = started("free-state");
    fmi2FMUstate s = NULL;
    EXPECT(g.get_state(c, &s) == fmi2OK && s != NULL, "fmi2GetFMUstate");
    EXPECT(g.free_state(c, &s) == fmi2OK, "fmi2FreeFMUstate");
    EXPECT(s == NULL, "fmi2FreeFMUstate left *FMUstate = %p (the standard requires NULL)", s);
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* 3: fmi2GetFMUstate into an existing state reuses it: same pointer, flat memory. */
static int check_state_reuse(int argc, char **argv) {
    int n = argc > 0 ? atoi(argv[0]) : 100000;
    fmi2Component c = started("state-reuse");
    fmi2FMUstate s = NULL;
    EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate");
    fmi2FMUstate first = s;
    for (int i = 0; i < n / 10; i++) g.get_state(c, &s);
    long before = rss_kb();
    for (int i = 0; i < n; i++) EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate %d", i);
    long grown = rss_kb() - before;
    EXPECT(s == first, "fmi2GetFMUstate into an existing state allocated a new one");
    EXPECT(grown < 2048, "%d calls of fmi2GetFMUstate into one state grew the process by %ld kB", n, grown);
    g.free_state(c, &s);
    g.free_instance(c);
    printf("PASS\nrss growth %ld kB\n", grown);
    return 0;
}

/* 4: a discarded step does not terminate the instance, neither after good steps nor after reset. */
static int check_discard(void) {
    fmi2Component c = started("discard");
    EXPECT(run_steps(&g, c, 10, 1.0, 0.5) == 0, "good steps");
    EXPECT(step(c, 0.01, 1e-3, NAN, 0.0) == fmi2Discard, "a NaN torque was not discarded");
    fmi2Boolean terminated = fmi2True;
    EXPECT(g.get_boolean_status(c, fmi2Terminated, &terminated) == fmi2OK && !terminated,
           "fmi2Terminated is true after one discarded step");
    EXPECT(step(c, 0.01, 1e-3, 1.0, 0.5) == fmi2OK, "the step after a discard was not OK");
    EXPECT(g.get_boolean_status(c, fmi2Terminated, &terminated) == fmi2OK && !terminated,
           "fmi2Terminated is true after a good step");
    EXPECT(g.reset(c) == fmi2OK, "fmi2Reset");
    EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK && g.enter_init(c) == fmi2OK &&
               g.exit_init(c) == fmi2OK, "initialization after fmi2Reset");
    EXPECT(run_steps(&g, c, 10, 1.0, 0.5) == 0, "steps after fmi2Reset");
    EXPECT(g.get_boolean_status(c, fmi2Terminated, &terminated) == fmi2OK && !terminated,
           "fmi2Terminated is true after fmi2Reset");
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* 5: a wrong GUID or fmuType ModelExchange gives NULL and a logged reason. */
static int check_guid_and_type(void) {
    int before = log_calls;
    fmi2Component c = g.instantiate("guid", fmi2CoSimulation, "{00000000-0000-0000-0000-000000000000}", g_uri,
                                    &CALLBACKS, fmi2False, fmi2False);
    EXPECT(c == NULL, "a wrong GUID gave an instance");
    EXPECT(log_calls > before, "no reason logged for the wrong GUID");
    before = log_calls;
    c = g.instantiate("me", fmi2ModelExchange, g_guid, g_uri, &CALLBACKS, fmi2False, fmi2False);
    EXPECT(c == NULL, "fmuType ModelExchange gave an instance of this co-simulation-only FMU");
    EXPECT(log_calls > before, "no reason logged for fmuType ModelExchange");
    printf("PASS\n");
    return 0;
}

/* 6: calls that cannot be done return fmi2Error (logged) and change nothing. */
static int check_refused_calls(void) {
    fmi2Component c = started("refused");
    EXPECT(run_steps(&g, c, 10, 1.0, 0.5) == 0, "good steps");
    double before[N_OUT], after[N_OUT], m = 99.0, x = 5.0, m_now = 0.0;
    outputs(c, before);
    fmi2ValueReference vr_m = VR_M, vr_x = VR_X;
    int logged = log_calls;
    EXPECT(g.set_real(c, &vr_m, 1, &m) == fmi2Error, "setting the fixed parameter m after initialization was not an error");
    EXPECT(g.get_real(c, &vr_m, 1, &m_now) == fmi2OK && m_now != 99.0, "m changed");
    EXPECT(g.set_real(c, &vr_x, 1, &x) == fmi2Error, "setting the output x was not an error");
    EXPECT(g.do_step(c, 0.5, 1e-3, fmi2True) == fmi2Error, "doStep at t = 0.5 s (FMU at 0.01 s) was not an error");
    EXPECT(log_calls >= logged + 3, "the refused calls were not logged");
    outputs(c, after);
    EXPECT(memcmp(before, after, sizeof before) == 0, "a refused call changed the outputs");
    EXPECT(step(c, 0.01, 1e-3, 1.0, 0.5) == fmi2OK, "the instance is not usable after refused calls");
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* 6, 11: a corrupt serialized state (payload from a file) is fmi2Error and nothing changes. */
static int check_corrupt_state(int argc, char **argv) {
    EXPECT(argc >= 1, "corrupt-state PAYLOAD_FILE");
    FILE *f = fopen(argv[0], "rb");
    EXPECT(f != NULL, "cannot read %s", argv[0]);
    static char payload[1 << 20];
    size_t n = fread(payload, 1, sizeof payload, f);
    fclose(f);
    fmi2Component c = started("corrupt");
    EXPECT(run_steps(&g, c, 50, 1.0, 0.5) == 0, "good steps");
    size_t size;
    fmi2Byte *good = serialized_state(c, &size);
    size_t header = header_size(good, size);
    fmi2Byte *bad = malloc(header + n);
    memcpy(bad, good, header);
    uint64_t len = n;
    if (header > 0) memcpy(bad + 24, &len, 8);
    memcpy(bad + header, payload, n);
    double before[N_OUT], after[N_OUT];
    outputs(c, before);
    fmi2FMUstate s = NULL;
    fmi2Status st = g.deserialize(c, bad, header + n, &s);
    if (st == fmi2OK) {
        st = g.set_state(c, s);
        EXPECT(st == fmi2Error, "a corrupt state was deserialized and restored with status %d", st);
    }
    EXPECT(st == fmi2Error, "fmi2DeSerializeFMUstate of a corrupt state returned %d, not fmi2Error", st);
    outputs(c, after);
    EXPECT(memcmp(before, after, sizeof before) == 0, "the corrupt state changed the outputs");
    EXPECT(step(c, 0.05, 1e-3, 1.0, 0.5) == fmi2OK, "not usable after the corrupt state");
    /* the good blob still restores */
    fmi2FMUstate ok = NULL;
    EXPECT(g.deserialize(c, good, size, &ok) == fmi2OK && g.set_state(c, ok) == fmi2OK, "the good state did not restore");
    g.free_state(c, &ok);
    g.free_state(c, &s);
    free(good);
    free(bad);
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* Prints the slave's part of a good serialized state (the test derives corrupt ones from it). */
static int check_dump_state(void) {
    fmi2Component c = started("dump");
    EXPECT(run_steps(&g, c, 50, 1.0, 0.5) == 0, "good steps");
    size_t size;
    fmi2Byte *data = serialized_state(c, &size);
    fwrite(data + header_size(data, size), 1, size - header_size(data, size), stdout);
    free(data);
    g.free_instance(c);
    return 0;
}

/* 7: the logger always gets a declared category (never NULL); fmi2SetDebugLogging is honoured. */
static int check_logger(void) {
    fmi2Component c = started_on(&g, "logger", 0);
    fmi2Status status;
    g.get_status(c, fmi2DoStepStatus, &status);
    g.cancel_step(c);
    double m = 1.0;
    fmi2ValueReference vr_m = VR_M;
    g.set_real(c, &vr_m, 1, &m);
    EXPECT(log_calls >= 2, "errors were not logged");
    /* logging off: a discarded step's message is not passed ... */
    int before = log_calls;
    EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard, "NaN torque not discarded");
    EXPECT(log_calls == before, "with logging off, a discard message was still passed: %s", log_last);
    /* ... until its category is switched on */
    const char *cats[] = {"logStatusDiscard"};
    EXPECT(g.set_debug_logging(c, fmi2True, 1, cats) == fmi2OK, "fmi2SetDebugLogging(logStatusDiscard)");
    EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard, "NaN torque not discarded");
    EXPECT(log_calls > before, "fmi2SetDebugLogging(logStatusDiscard) did not switch on the discard message");
    const char *unknown[] = {"cppfmu"};
    EXPECT(g.set_debug_logging(c, fmi2True, 1, unknown) == fmi2Error, "an undeclared category was accepted");
    EXPECT(g.set_debug_logging(c, fmi2True, 0, NULL) == fmi2OK, "fmi2SetDebugLogging(all)");
    step(c, 0.0, 1e-3, NAN, 0.0);
    EXPECT(log_null_category == 0, "the logger was called %d times with category NULL", log_null_category);
    EXPECT(log_undeclared == 0, "the logger was called with the undeclared category '%s'", log_undeclared_name);
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* 9: many tiny steps, then exit from main (the test runs this 100 times, and under valgrind). */
static int check_exit(void) {
    fmi2Component c = started("exit");
    for (int k = 0; k < 2000; k++)
        EXPECT(step(c, k * 1e-6, 1e-6, 1.0, 0.5) == fmi2OK, "step %d", k);
    g.terminate(c);
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* 10: instantiate/free N times with flat memory. */
static int check_instantiate_free(int argc, char **argv) {
    int n = argc > 0 ? atoi(argv[0]) : 1000;
    for (int i = 0; i < n / 10; i++) g.free_instance(started("cycle"));
    long before = rss_kb();
    for (int i = 0; i < n; i++) {
        fmi2Component c = started("cycle");
        EXPECT(step(c, 0.0, 1e-3, 1.0, 0.5) == fmi2OK, "step in cycle %d", i);
        g.free_instance(c);
    }
    long grown = rss_kb() - before;
    EXPECT(grown < 4096, "%d instantiate/free cycles grew the process by %ld kB", n, grown);
    printf("PASS\nrss growth %ld kB over %d cycles\n", grown, n);
    return 0;
}

/* FMU states the host never freed end with their instance: flat memory over many cycles. */
static int check_states_freed_with_instance(void) {
    long before = 0;
    for (int cycle = 0; cycle < 60; cycle++) {
        if (cycle == 10) before = rss_kb();
        fmi2Component c = started("states");
        for (int i = 0; i < 200; i++) {
            fmi2FMUstate s = NULL;
            EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate");
        }
        g.free_instance(c);
    }
    long grown = rss_kb() - before;
    EXPECT(grown < 4096, "10,000 states left to fmi2FreeInstance grew the process by %ld kB", grown);
    printf("PASS\nrss growth %ld kB\n", grown);
    return 0;
}

/* 12: doStep before initialization is an error. */
static int check_step_before_init(void) {
    fmi2Component c = instantiate_on(&g, "early", 0);
    EXPECT(g.do_step(c, 0.0, 1e-3, fmi2True) == fmi2Error, "doStep right after fmi2Instantiate was not an error");
    EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK && g.enter_init(c) == fmi2OK, "initialization");
    EXPECT(g.do_step(c, 0.0, 1e-3, fmi2True) == fmi2Error, "doStep in initialization mode was not an error");
    EXPECT(g.exit_init(c) == fmi2OK && step(c, 0.0, 1e-3, 1.0, 0.5) == fmi2OK, "doStep after initialization");
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* N instances at once, instance i driven with tau_right = 1 + i / N: prints each final x. */
static int check_instances(int argc, char **argv) {
    int n = argc > 0 ? atoi(argv[0]) : 50;
    fmi2Component *cs = calloc((size_t)n, sizeof *cs);
    for (int i = 0; i < n; i++) {
        char name[32];
        snprintf(name, sizeof name, "plant%d", i);
        cs[i] = started(name);
    }
    for (int k = 0; k < 500; k++)
        for (int i = 0; i < n; i++)
            EXPECT(step(cs[i], k * 1e-3, 1e-3, 1.0 + (double)i / n, 0.5) == fmi2OK, "step %d of instance %d", k, i);
    printf("PASS\n");
    for (int i = 0; i < n; i++) {
        double out[N_OUT];
        outputs(cs[i], out);
        printf("%.17g\n", out[0]);
        g.free_instance(cs[i]);
    }
    free(cs);
    return 0;
}

/* Two threads, each with its own instance (tau_right 1.0 and 2.0): prints both outputs. */
typedef struct {
    fmi2Component c;
    double tau_r;
    int failed;
    double out[N_OUT];
} Job;

static void *thread_main(void *arg) {
    Job *job = arg;
    job->failed = run_steps(&g, job->c, 2000, job->tau_r, 0.5);
    if (g.get_real(job->c, OUT_VRS, N_OUT, job->out) != fmi2OK) job->failed = 1;
    return NULL;
}

static int check_threads(void) {
    Job jobs[2] = {{started("thread0"), 1.0, 0, {0}}, {started("thread1"), 2.0, 0, {0}}};
    pthread_t th[2];
    for (int i = 0; i < 2; i++) pthread_create(&th[i], NULL, thread_main, &jobs[i]);
    for (int i = 0; i < 2; i++) pthread_join(th[i], NULL);
    EXPECT(!jobs[0].failed && !jobs[1].failed, "a step in a thread was not OK");
    printf("PASS\n");
    for (int i = 0; i < 2; i++) {
        print_outputs(jobs[i].out);
        g.free_instance(jobs[i].c);
    }
    return 0;
}

/* One instance stepped by N short-lived threads in turn, 5 steps each (a host's thread pool that
 * replaces its threads): every step OK, and each thread's Python state is gone with the thread
 * (flat memory). Prints the outputs after the 5 N steps. */
typedef struct {
    fmi2Component c;
    int first;
    int failed;
} Turn;

static void *turn_main(void *arg) {
    Turn *turn = arg;
    for (int k = turn->first; k < turn->first + 5; k++)
        if (step(turn->c, k * 1e-3, 1e-3, 1.0, 0.5) != fmi2OK) turn->failed = 1;
    return NULL;
}

static int check_thread_churn(int argc, char **argv) {
    int n = argc > 0 ? atoi(argv[0]) : 2000;
    fmi2Component c = started("churn");
    long before = 0;
    for (int i = 0; i < n; i++) {
        if (i == n / 10) before = rss_kb();
        Turn turn = {c, 5 * i, 0};
        pthread_t th;
        EXPECT(pthread_create(&th, NULL, turn_main, &turn) == 0, "pthread_create");
        pthread_join(th, NULL);
        EXPECT(!turn.failed, "a step of thread %d was not OK", i);
    }
    long grown = rss_kb() - before;
    EXPECT(grown < 2048, "%d threads grew the process by %ld kB", n - n / 10, grown);
    double out[N_OUT];
    outputs(c, out);
    printf("PASS\n");
    print_outputs(out);
    fprintf(stderr, "rss growth %ld kB over %d threads\n", grown, n - n / 10);
    g.free_instance(c);
    return 0;
}

/* The FMU loaded twice from two paths (two extracted copies): both step, each its own way. */
static int check_two_copies(int argc, char **argv) {
    EXPECT(argc >= 2, "two-copies BINARY2 URI2");
    Fmu other = load(argv[0]);
    EXPECT(other.lib != g.lib, "the second path gave the same library");
    fmi2Component a = started("first");
    const char *uri = g_uri;
    g_uri = argv[1];
    fmi2Component b = started_on(&other, "second", 0);
    g_uri = uri;
    for (int k = 0; k < 1000; k++) {
        EXPECT(step(a, k * 1e-3, 1e-3, 1.5, 0.5) == fmi2OK, "step of the first copy");
        EXPECT(step_on(&other, b, k * 1e-3, 1e-3, 1.5, 0.5) == fmi2OK, "step of the second copy");
    }
    double oa[N_OUT], ob[N_OUT];
    outputs(a, oa);
    outputs_on(&other, b, ob);
    EXPECT(memcmp(oa, ob, sizeof oa) == 0, "the two copies disagree");
    printf("PASS\n");
    print_outputs(oa);
    g.free_instance(a);
    other.free_instance(b);
    return 0;
}

/* ---- FMI 2.0 conformance: states, stopTime, logging, resource URIs, memory callbacks -------------- */

static void set_real1(fmi2Component c, fmi2ValueReference vr, double value) {
    EXPECT(g.set_real(c, &vr, 1, &value) == fmi2OK, "fmi2SetReal(vr %u = %g)", vr, value);
}

/* Serializes s, deserializes the bytes into a new state, and checks that serializing that gives the
 * same bytes (a round trip is exact); returns the new state. */
static fmi2FMUstate round_trip(fmi2Component c, fmi2FMUstate s) {
    size_t size = 0, size2 = 0;
    EXPECT(g.state_size(c, s, &size) == fmi2OK, "fmi2SerializedFMUstateSize");
    fmi2Byte *data = malloc(size);
    EXPECT(g.serialize(c, s, data, size) == fmi2OK, "fmi2SerializeFMUstate");
    fmi2FMUstate copy = NULL;
    log_mark();
    EXPECT(g.deserialize(c, data, size, &copy) == fmi2OK, "fmi2DeSerializeFMUstate of the FMU's own bytes: %s", log_last);
    EXPECT(g.state_size(c, copy, &size2) == fmi2OK && size2 == size, "the deserialized state serializes to another size");
    fmi2Byte *data2 = malloc(size2);
    EXPECT(g.serialize(c, copy, data2, size2) == fmi2OK, "fmi2SerializeFMUstate of the deserialized state");
    EXPECT(memcmp(data, data2, size) == 0, "serialize -> deserialize -> serialize changed the bytes");
    free(data);
    free(data2);
    return copy;
}

/* FMI 2.0, 2.1.8: every state fmi2GetFMUstate returned restores (fmi2SetFMUstate, and through
 * its serialized bytes), whatever the values in it: a NaN or infinite torque set for the next step
 * (which the step refuses, before and after the restore), parameters inconsistent for the moment
 * while they are set one by one, parameters that initialization refused. */
static int check_state_restores(void) {
    const double bad[] = {NAN, INFINITY, -INFINITY};
    for (int b = 0; b < 3; b++) {
        fmi2Component c = started("restore"), twin = started("twin");
        EXPECT(run_steps(&g, c, 10, 1.0, 0.5) == 0 && run_steps(&g, twin, 10, 1.0, 0.5) == 0, "good steps");
        double tau[2] = {bad[b], 1.0}, before[N_OUT], after[N_OUT];
        EXPECT(g.set_real(c, IN_VRS, 2, tau) == fmi2OK, "fmi2SetReal of a non-finite torque");
        outputs(c, before);
        fmi2FMUstate s = NULL;
        EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate with tau_right = %g", bad[b]);
        EXPECT(g.do_step(c, 0.01, 1e-3, fmi2True) == fmi2Discard, "the step with tau_right = %g was not discarded", bad[b]);
        log_mark();
        EXPECT(g.set_state(c, s) == fmi2OK, "fmi2SetFMUstate of the FMU's own state (tau_right = %g): %s", bad[b], log_last);
        fmi2FMUstate copy = round_trip(c, s);
        EXPECT(g.set_state(c, copy) == fmi2OK, "fmi2SetFMUstate of the deserialized state (tau_right = %g)", bad[b]);
        outputs(c, after);
        EXPECT(memcmp(before, after, sizeof before) == 0, "restoring changed the outputs");
        EXPECT(g.do_step(c, 0.01, 1e-3, fmi2True) == fmi2Discard, "the restored tau_right = %g reached the model", bad[b]);
        for (int k = 10; k < 20; k++) {
            EXPECT(step(c, k * 1e-3, 1e-3, 1.0, 0.5) == fmi2OK && step(twin, k * 1e-3, 1e-3, 1.0, 0.5) == fmi2OK, "steps");
        }
        outputs(c, before);
        outputs(twin, after);
        EXPECT(memcmp(before, after, sizeof before) == 0, "after the restore the instance is not its twin that saw no bad torque");
        g.free_state(c, &copy);
        g.free_state(c, &s);
        g.free_instance(c);
        g.free_instance(twin);
    }
    /* parameters set one by one: m = 100 first makes I = 5 < m d^2 = 6.25 until I is set */
    fmi2Component c = instantiate_on(&g, "params", 0);
    set_real1(c, VR_M, 100.0);
    fmi2FMUstate s = NULL;
    EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate with m = 100, I = 5");
    set_real1(c, VR_I, 10.0);
    log_mark();
    EXPECT(g.set_state(c, s) == fmi2OK, "fmi2SetFMUstate of a state with m = 100, I = 5 (instantiated): %s", log_last);
    fmi2FMUstate copy = round_trip(c, s);
    EXPECT(g.set_state(c, copy) == fmi2OK, "fmi2SetFMUstate of the deserialized state with m = 100, I = 5");
    /* restored exactly: I is 5 again, so initialization refuses m = 100 until I is set */
    EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK && g.enter_init(c) == fmi2OK, "initialization");
    EXPECT(g.exit_init(c) == fmi2Error, "the restored parameters m = 100, I = 5 were accepted: not restored exactly");
    /* a state taken after initialization refused the parameters restores too */
    fmi2FMUstate refused = NULL;
    EXPECT(g.get_state(c, &refused) == fmi2OK, "fmi2GetFMUstate after a refused initialization");
    set_real1(c, VR_I, 10.0);
    EXPECT(g.exit_init(c) == fmi2OK, "fmi2ExitInitializationMode after I = 10");
    EXPECT(step(c, 0.0, 1e-3, 1.0, 0.5) == fmi2OK, "a step with m = 100, I = 10");
    EXPECT(g.set_state(c, refused) == fmi2OK, "fmi2SetFMUstate of the state after a refused initialization: %s", log_last);
    fmi2FMUstate refused_copy = round_trip(c, refused);
    EXPECT(g.set_state(c, refused_copy) == fmi2OK, "fmi2SetFMUstate of its deserialized copy");
    EXPECT(g.exit_init(c) == fmi2Error, "the restored state is not in initialization mode with I = 5");
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* FMI 2.0, 2.1.6: a step past fmi2SetupExperiment's stopTime is fmi2Error (logged as such, state
 * unchanged); a step ending at stopTime up to rounding (1e-9 * max(1, |stopTime|)) is done. */
static int check_stop_time(void) {
    const double stop = 1.0;
    fmi2Component c = instantiate_on(&g, "stop", 1);
    EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2True, stop) == fmi2OK, "fmi2SetupExperiment(stopTime = 1)");
    EXPECT(g.enter_init(c) == fmi2OK && g.exit_init(c) == fmi2OK, "initialization");
    EXPECT(step(c, 0.0, 0.6, 1.0, 0.5) == fmi2OK, "the step 0 -> 0.6 s");
    double before[N_OUT], after[N_OUT];
    outputs(c, before);
    log_mark();
    EXPECT(step(c, 0.6, 0.6, 1.0, 0.5) == fmi2Error, "the step 0.6 -> 1.2 s past stopTime = 1 s was not fmi2Error");
    EXPECT(logged_since_mark() > 0 && logged_only(fmi2Error) && strcmp(log_last_category, "logStatusError") == 0 &&
               strstr(log_last, "stopTime") != NULL,
           "the step past stopTime was not logged as an fmi2Error in logStatusError: [%d %s] %s", log_last_status,
           log_last_category, log_last);
    outputs(c, after);
    EXPECT(memcmp(before, after, sizeof before) == 0, "the refused step changed the outputs");
    fmi2FMUstate s = NULL;
    EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate at 0.6 s");
    /* the host's clock: 0.6 + 0.4 rounded, or a sum of many small steps, ends within 1e-9 of 1 s */
    EXPECT(step(c, 0.6, 0.4 + 0.5e-9, 1.0, 0.5) == fmi2OK, "a step ending 0.5e-9 s past stopTime (rounding) was refused");
    EXPECT(step(c, 1.0 + 0.5e-9, 1e-3, 1.0, 0.5) == fmi2Error, "a step after stopTime was not fmi2Error");
    /* stopTime belongs to the experiment, not to a state: fmi2SetFMUstate keeps it ... */
    EXPECT(g.set_state(c, s) == fmi2OK, "fmi2SetFMUstate");
    EXPECT(step(c, 0.6, 0.4 + 2e-9, 1.0, 0.5) == fmi2Error, "a step ending 2e-9 s past stopTime was done");
    fmi2FMUstate copy = round_trip(c, s);
    /* ... fmi2Reset clears it, and a new experiment has its own */
    EXPECT(g.reset(c) == fmi2OK, "fmi2Reset");
    EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK && g.enter_init(c) == fmi2OK && g.exit_init(c) == fmi2OK,
           "initialization without stopTime");
    EXPECT(step(c, 0.0, 5.0, 1.0, 0.5) == fmi2OK, "after fmi2Reset, a new experiment without stopTime still had one");
    EXPECT(g.set_state(c, copy) == fmi2OK, "fmi2SetFMUstate of the deserialized state");
    EXPECT(step(c, 0.6, 0.6, 1.0, 0.5) == fmi2OK, "the restored state brought the old experiment's stopTime along");
    /* a large stopTime: the tolerance is relative */
    fmi2Component big = instantiate_on(&g, "stop-big", 0);
    EXPECT(g.setup(big, fmi2False, 0.0, 1e6, fmi2True, 1e6 + 1.0) == fmi2OK && g.enter_init(big) == fmi2OK &&
               g.exit_init(big) == fmi2OK, "initialization at 1e6 s");
    EXPECT(step(big, 1e6, 1.0 + 1e-4, 1.0, 0.5) == fmi2OK, "a step ending 1e-4 s past stopTime = 1e6 + 1 s (rounding)");
    g.free_instance(big);
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* FMI 2.0, 2.2.4: logAll is "Log all messages": fmi2SetDebugLogging(on, {"logAll"}) passes every
 * message, off none (but errors); with loggingOn = false nothing but errors is passed. */
static int check_log_all(void) {
    const char *all[] = {"logAll"}, *discard[] = {"logStatusDiscard"};
    fmi2Component c = started_on(&g, "log-all", 0);
    log_mark();
    EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard && logged_since_mark() == 0,
           "with loggingOn = false, a discard was logged: %s", log_last);
    EXPECT(g.set_debug_logging(c, fmi2True, 1, all) == fmi2OK, "fmi2SetDebugLogging(on, logAll)");
    log_mark();
    EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard, "NaN torque not discarded");
    EXPECT(logged_since_mark() == 1 && logged_only(fmi2Discard) && strcmp(log_last_category, "logStatusDiscard") == 0,
           "logAll on: the discard was not logged (%d messages, last [%d %s])", logged_since_mark(), log_last_status,
           log_last_category);
    EXPECT(g.set_debug_logging(c, fmi2False, 1, all) == fmi2OK, "fmi2SetDebugLogging(off, logAll)");
    log_mark();
    EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard && logged_since_mark() == 0,
           "logAll off: a discard was still logged: %s", log_last);
    /* single categories still switch on their own, and logAll off switches them off again */
    EXPECT(g.set_debug_logging(c, fmi2True, 1, discard) == fmi2OK, "fmi2SetDebugLogging(on, logStatusDiscard)");
    log_mark();
    EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard && logged_since_mark() == 1, "logStatusDiscard on: not logged");
    EXPECT(g.set_debug_logging(c, fmi2False, 1, all) == fmi2OK, "fmi2SetDebugLogging(off, logAll)");
    log_mark();
    EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard && logged_since_mark() == 0, "logAll off left logStatusDiscard on");
    /* errors are always logged */
    log_mark();
    EXPECT(g.do_step(c, 0.5, 1e-3, fmi2True) == fmi2Error && logged_since_mark() == 1 && logged_only(fmi2Error),
           "with every category off, an error was not logged");
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

/* FMI 2.0, 2.1.3: a message's status is the status its call returns; fmi2Discard and fmi2Warning
 * messages only with logging on. Invalid parameters: fmi2ExitInitializationMode is fmi2Error, the
 * instance stays in initialization mode (nothing steps) until they are corrected. */
static int check_log_status(void) {
    for (int logging = 0; logging <= 1; logging++) {
        fmi2Component c = instantiate_on(&g, "log-status", logging);
        EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK && g.enter_init(c) == fmi2OK, "initialization");
        set_real1(c, VR_M, -1.0);
        log_mark();
        fmi2Status s = g.exit_init(c);
        EXPECT(s == fmi2Error, "fmi2ExitInitializationMode with m = -1 returned %d, not fmi2Error", s);
        EXPECT(logged_since_mark() > 0 && logged_only(fmi2Error) && strstr(log_last, "m_kg") != NULL,
               "fmi2ExitInitializationMode with m = -1: the messages' statuses (%d..%d) are not fmi2Error, or do not "
               "name m: %s", log_min_status, log_max_status, log_last);
        log_mark();
        s = g.do_step(c, 0.0, 1e-3, fmi2True);
        EXPECT(s == fmi2Error && logged_since_mark() > 0 && logged_only(fmi2Error),
               "fmi2DoStep after the refused initialization returned %d (messages %d..%d)", s, log_min_status, log_max_status);
        set_real1(c, VR_M, 20.0);
        log_mark();
        EXPECT(g.exit_init(c) == fmi2OK && logged_since_mark() == 0, "fmi2ExitInitializationMode with m corrected: %s", log_last);
        log_mark();
        EXPECT(step(c, 0.0, 1e-3, NAN, 0.0) == fmi2Discard, "NaN torque not discarded");
        EXPECT(logging ? logged_since_mark() == 1 && logged_only(fmi2Discard) : logged_since_mark() == 0,
               "loggingOn = %d: %d messages for the discarded step (statuses %d..%d)", logging, logged_since_mark(),
               log_min_status, log_max_status);
        log_mark();
        EXPECT(step(c, 0.0, 1e-3, 1.0, 0.5) == fmi2OK && logged_since_mark() == 0, "a good step logged: %s", log_last);
        g.free_instance(c);
    }
    printf("PASS\n");
    return 0;
}

/* canBeInstantiatedOnlyOncePerProcess = false: every spelling of the resources directory (the
 * arguments) instantiates next to the first instance. */
static int check_same_directory(int argc, char **argv) {
    fmi2Component first = started("first");
    EXPECT(run_steps(&g, first, 10, 1.0, 0.5) == 0, "steps of the first instance");
    for (int i = 0; i < argc; i++) {
        log_mark();
        fmi2Component c = g.instantiate("again", fmi2CoSimulation, g_guid, argv[i], &CALLBACKS, fmi2False, fmi2False);
        EXPECT(c != NULL, "fmi2Instantiate(%s) returned NULL next to an instance of %s: %s", argv[i], g_uri, log_last);
        EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK && g.enter_init(c) == fmi2OK &&
                   g.exit_init(c) == fmi2OK && run_steps(&g, c, 10, 1.0, 0.5) == 0,
               "the instance of %s does not run", argv[i]);
        g.free_instance(c);
    }
    g.free_instance(first);
    printf("PASS\n");
    return 0;
}

/* A copy of the FMU extracted elsewhere (the argument) is another directory: this library runs the
 * first one's slave, so it refuses the copy with a reason (the copy's own library runs it). */
static int check_other_directory(int argc, char **argv) {
    EXPECT(argc >= 1, "other-directory URI");
    fmi2Component first = started("first");
    log_mark();
    fmi2Component c = g.instantiate("other", fmi2CoSimulation, g_guid, argv[0], &CALLBACKS, fmi2False, fmi2False);
    EXPECT(c == NULL, "a copy in another directory was instantiated by the first copy's library");
    EXPECT(logged_since_mark() > 0 && strstr(log_last, "extracted elsewhere") != NULL, "no reason logged: %s", log_last);
    g.free_instance(first);
    printf("PASS\n");
    return 0;
}

/* canNotUseMemoryManagementFunctions = true: a host may pass NULL allocateMemory/freeMemory. */
static int check_no_memory_callbacks(void) {
    static const fmi2CallbackFunctions no_memory = {logger, NULL, NULL, NULL, NULL};
    fmi2Component c = g.instantiate("no-memory", fmi2CoSimulation, g_guid, g_uri, &no_memory, fmi2False, fmi2True);
    EXPECT(c != NULL, "fmi2Instantiate with allocateMemory = freeMemory = NULL: %s", log_last);
    EXPECT(g.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK && g.enter_init(c) == fmi2OK && g.exit_init(c) == fmi2OK,
           "initialization");
    EXPECT(run_steps(&g, c, 100, 1.0, 0.5) == 0, "steps");
    fmi2FMUstate s = NULL;
    EXPECT(g.get_state(c, &s) == fmi2OK, "fmi2GetFMUstate");
    fmi2FMUstate copy = round_trip(c, s);
    EXPECT(g.set_state(c, copy) == fmi2OK, "fmi2SetFMUstate");
    EXPECT(step(c, 0.1, 1e-3, NAN, 0.0) == fmi2Discard, "a discarded step (logged)");
    g.free_state(c, &copy);
    g.free_state(c, &s);
    EXPECT(g.reset(c) == fmi2OK, "fmi2Reset");
    g.free_instance(c);
    printf("PASS\n");
    return 0;
}

int main(int argc, char **argv) {
    if (argc < 5) {
        fprintf(stderr, "usage: c_host BINARY GUID RESOURCE_URI CHECK [ARGS...]\n");
        return 64;
    }
    quiet = getenv("C_HOST_QUIET") != NULL;
    g = load(argv[1]);
    g_guid = argv[2];
    g_uri = argv[3];
    const char *check = argv[4];
    int n = argc - 5;
    char **args = argv + 5;
    setvbuf(stdout, NULL, _IOLBF, 0);
    if (strcmp(check, "run") == 0) return check_run(n, args);
    if (strcmp(check, "uri-ok") == 0) return check_uri_ok(n, args);
    if (strcmp(check, "uri-rejected") == 0) return check_uri_rejected();
    if (strcmp(check, "free-state") == 0) return check_free_state();
    if (strcmp(check, "state-reuse") == 0) return check_state_reuse(n, args);
    if (strcmp(check, "discard") == 0) return check_discard();
    if (strcmp(check, "guid-and-type") == 0) return check_guid_and_type();
    if (strcmp(check, "refused-calls") == 0) return check_refused_calls();
    if (strcmp(check, "corrupt-state") == 0) return check_corrupt_state(n, args);
    if (strcmp(check, "dump-state") == 0) return check_dump_state();
    if (strcmp(check, "logger") == 0) return check_logger();
    if (strcmp(check, "exit") == 0) return check_exit();
    if (strcmp(check, "instantiate-free") == 0) return check_instantiate_free(n, args);
    if (strcmp(check, "step-before-init") == 0) return check_step_before_init();
    if (strcmp(check, "states-freed-with-instance") == 0) return check_states_freed_with_instance();
    if (strcmp(check, "instances") == 0) return check_instances(n, args);
    if (strcmp(check, "threads") == 0) return check_threads();
    if (strcmp(check, "thread-churn") == 0) return check_thread_churn(n, args);
    if (strcmp(check, "two-copies") == 0) return check_two_copies(n, args);
    if (strcmp(check, "state-restores") == 0) return check_state_restores();
    if (strcmp(check, "stop-time") == 0) return check_stop_time();
    if (strcmp(check, "log-all") == 0) return check_log_all();
    if (strcmp(check, "log-status") == 0) return check_log_status();
    if (strcmp(check, "same-directory") == 0) return check_same_directory(n, args);
    if (strcmp(check, "other-directory") == 0) return check_other_directory(n, args);
    if (strcmp(check, "no-memory-callbacks") == 0) return check_no_memory_callbacks();
    fprintf(stderr, "unknown check %s\n", check);
    return 64;
}
