/* Times the plant FMU's step (fmi2SetReal + fmi2DoStep + fmi2GetReal, 1 ms) in a plain C host,
 * where the embedded interpreter is the only one in the process.
 *
 * usage: step_timer BINARY GUID RESOURCE_URI STEPS   prints the mean time of one step in us */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env, (void)name, (void)status, (void)category, (void)message;
}

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc < 5) return 64;
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) return 2;
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)dlsym(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter = (fmi2EnterInitializationModeTYPE *)dlsym(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_init = (fmi2ExitInitializationModeTYPE *)dlsym(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)dlsym(lib, "fmi2SetReal");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)dlsym(lib, "fmi2GetReal");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)dlsym(lib, "fmi2DoStep");
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("timer", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    if (c == NULL || setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) || enter(c) || exit_init(c)) return 3;
    const fmi2ValueReference in[2] = {0, 1}, out[11] = {2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12};
    const double tau[2] = {1.0, 0.5};
    double values[11], t = 0.0;
    int steps = atoi(argv[4]);
    double t0 = now_s();
    for (int i = 0; i < steps; i++) {
        if (set_real(c, in, 2, tau) || do_step(c, t, 1e-3, fmi2True) || get_real(c, out, 11, values)) return 4;
        t += 1e-3;
    }
    printf("%.6f\n", (now_s() - t0) / steps * 1e6);
    return 0;
}
