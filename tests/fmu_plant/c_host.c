/* A minimal FMI 2.0 co-simulation host in C, to prove the FMU loads without LD_PRELOAD.
 *
 * usage: c_host BINARY GUID RESOURCE_URI STEPS DT TAU_RIGHT TAU_LEFT VR_TAU_RIGHT VR_TAU_LEFT VR_OUT...
 * prints "status N" (bitwise OR of every call's fmi2Status) and one output value per line.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*free)(void *);
    void *step_finished;
    void *env;
} callbacks_t;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    va_list ap;
    (void)env;
    va_start(ap, message);
    fprintf(stderr, "[%s %d %s] ", name, status, category);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

#define SYM(type, name)                                          \
    __typeof__(type) *name = (__typeof__(type) *)dlsym(lib, #name); \
    if (!name) { printf("missing symbol %s\n", #name); return 3; }

int main(int argc, char **argv) {
    if (argc < 11) { fprintf(stderr, "usage: see source\n"); return 1; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("dlopen failed: %s\n", dlerror()); return 2; }
    SYM(const char *(void), fmi2GetVersion)
    SYM(void *(const char *, int, const char *, const char *, const callbacks_t *, int, int), fmi2Instantiate)
    SYM(int(void *, int, double, double, int, double), fmi2SetupExperiment)
    SYM(int(void *), fmi2EnterInitializationMode)
    SYM(int(void *), fmi2ExitInitializationMode)
    SYM(int(void *, const unsigned *, size_t, const double *), fmi2SetReal)
    SYM(int(void *, const unsigned *, size_t, double *), fmi2GetReal)
    SYM(int(void *, double, double, int), fmi2DoStep)
    SYM(int(void *), fmi2Terminate)
    SYM(void(void *), fmi2FreeInstance)

    printf("version %s\n", fmi2GetVersion());
    callbacks_t cb = {logger, calloc, free, NULL, NULL};
    void *c = fmi2Instantiate("c_host", 1 /* fmi2CoSimulation */, argv[2], argv[3], &cb, 0, 0);
    if (!c) { printf("instantiate failed\n"); return 4; }
    int steps = atoi(argv[4]);
    double dt = atof(argv[5]);
    double tau[2] = {atof(argv[6]), atof(argv[7])};
    unsigned in_vr[2] = {(unsigned)atoi(argv[8]), (unsigned)atoi(argv[9])};
    int n_out = argc - 10;
    unsigned *out_vr = calloc(n_out, sizeof *out_vr);
    double *out = calloc(n_out, sizeof *out);
    for (int i = 0; i < n_out; i++) out_vr[i] = (unsigned)atoi(argv[10 + i]);

    int status = fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0);
    status |= fmi2EnterInitializationMode(c);
    status |= fmi2ExitInitializationMode(c);
    for (int i = 0; i < steps; i++) {
        status |= fmi2SetReal(c, in_vr, 2, tau);
        status |= fmi2DoStep(c, i * dt, dt, 1);
    }
    status |= fmi2GetReal(c, out_vr, n_out, out);
    printf("status %d\n", status);
    for (int i = 0; i < n_out; i++) printf("%.17g\n", out[i]);
    status |= fmi2Terminate(c);
    fmi2FreeInstance(c);
    free(out_vr);
    free(out);
    return status == 0 ? 0 : 5;
}
