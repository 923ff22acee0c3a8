/* A minimal FMI 2.0 co-simulation master in plain C (no fmpy): proves the
 * arm FMU runs in any master. Used by tests/test_fmu_build.py.
 *
 * usage: fmi2_master LIB.so GUID RESOURCE_URI N STEPS DT q0[1..N] tau[1..N]
 * Sets q0 (value references N*5 .. N*6-1), holds tau (0 .. N-1) for STEPS
 * steps of DT and prints, one "%.17g" per line: q[1..N] and qd[1..N] as read
 * in Initialization Mode (after setting q0), then q[1..N] and qd[1..N]
 * (value references N .. 3N-1) after the steps. Then it makes life-cycle
 * calls in a wrong state and prints one line "NAME STATUS" for each
 * (fmi2Error = 3 is what the FMU must return; its log goes to stderr). */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status st, fmi2String cat,
                   fmi2String msg, ...) {
    (void)env;
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "[%s %d %s] ", name, (int)st, cat);
    vfprintf(stderr, msg, ap);
    fprintf(stderr, "\n");
    va_end(ap);
}

#define LOAD(T, name) T name = (T)dlsym(h, #name); if (!name) { fprintf(stderr, "missing %s\n", #name); return 3; }
#define CHECK(call) if ((call) != fmi2OK) { fprintf(stderr, "%s failed\n", #call); return 4; }

int main(int argc, char **argv) {
    if (argc < 7) { fprintf(stderr, "usage: %s LIB GUID URI N STEPS DT q0... tau...\n", argv[0]); return 2; }
    int n = atoi(argv[4]), steps = atoi(argv[5]);
    double dt = atof(argv[6]);
    if (argc != 7 + 2 * n) { fprintf(stderr, "expected %d numbers after DT\n", 2 * n); return 2; }
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    LOAD(fmi2InstantiateTYPE *, fmi2Instantiate)
    LOAD(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    LOAD(fmi2SetRealTYPE *, fmi2SetReal)
    LOAD(fmi2GetRealTYPE *, fmi2GetReal)
    LOAD(fmi2DoStepTYPE *, fmi2DoStep)
    LOAD(fmi2TerminateTYPE *, fmi2Terminate)
    LOAD(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("master", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "fmi2Instantiate returned NULL\n"); return 4; }
    fmi2ValueReference *vr = malloc(2 * n * sizeof *vr);
    double *v = malloc(2 * n * sizeof *v);
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(fmi2EnterInitializationMode(c))
    for (int i = 0; i < n; ++i) { vr[i] = 5 * n + i; v[i] = atof(argv[7 + i]); }
    CHECK(fmi2SetReal(c, vr, n, v))
    for (int i = 0; i < 2 * n; ++i) vr[i] = n + i;  /* InitialUnknowns q, qd: the start values now */
    CHECK(fmi2GetReal(c, vr, 2 * n, v))
    for (int i = 0; i < 2 * n; ++i) printf("%.17g\n", v[i]);
    printf("fmi2EnterInitializationMode-again %d\n", (int)fmi2EnterInitializationMode(c));
    CHECK(fmi2ExitInitializationMode(c))
    for (int i = 0; i < n; ++i) { vr[i] = i; v[i] = atof(argv[7 + n + i]); }
    for (int k = 0; k < steps; ++k) {
        CHECK(fmi2SetReal(c, vr, n, v))
        CHECK(fmi2DoStep(c, k * dt, dt, fmi2True))
    }
    for (int i = 0; i < 2 * n; ++i) vr[i] = n + i;
    CHECK(fmi2GetReal(c, vr, 2 * n, v))
    for (int i = 0; i < 2 * n; ++i) printf("%.17g\n", v[i]);
    printf("fmi2SetupExperiment-after-init %d\n", (int)fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(fmi2Terminate(c))
    printf("fmi2Terminate-again %d\n", (int)fmi2Terminate(c));
    printf("fmi2DoStep-after-terminate %d\n", (int)fmi2DoStep(c, steps * dt, dt, fmi2True));
    fmi2FreeInstance(c);
    dlclose(h);
    return 0;
}
