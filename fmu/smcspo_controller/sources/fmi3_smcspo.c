/*
 * FMI 3.0 co-simulation interface of the SMCSPO + ES controller: a thin layer
 * over the FMI 2.0 wrapper (fmi2_smcspo.c, compiled into the same library), so
 * both interfaces run the very same code and give the same numbers.
 *
 * Variables: every per-joint variable "name[j]" of FMI 2.0 is one FMI 3.0 array
 * "name" of SMCSPO_MAX_JOINTS elements whose value reference is the block base
 * VR_NAME (element j has the FMI 2.0 value reference VR_NAME + j); scalars keep
 * their value references; Integer -> Int32; the independent variable "time"
 * has VR_TIME3. Life cycle: fmi3EnterInitializationMode = fmi2SetupExperiment +
 * fmi2EnterInitializationMode; no event mode, no intermediate update, no early
 * return. Step semantics as in FMI 2.0 (see the README).
 */
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"
#include "smcspo_core.h"
#include "smcspo_vr.h"

#define VR_TIME3 9000
#define MAX_EXPAND 512 /* FMI 2.0 value references of one call */

#define FMI3_FMU_NAME "the controller FMU"
#define FMI3_FMU_TYPES "Float64/Int32/Boolean"
#include "fmi3_common.inc"

typedef struct {
    fmi3_logger lg; /* first: an instance is its logger for fmi3_fail */
    fmi2Component c2;
} smc3_instance;

/* The FMI 2.0 layer's messages name its own calls and terms; the FMI 3.0 master sees the FMI 3.0
 * ones (longest names first, so that fmi2GetRealStatus is not read as fmi2GetReal + "Status"). */
static const char *const RENAME[][2] = {
    {"fmi2ExitInitializationMode", "fmi3ExitInitializationMode"},
    {"fmi2EnterInitializationMode", "fmi3EnterInitializationMode"},
    {"fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"},
    {"fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"},
    {"fmi2SerializeFMUstate", "fmi3SerializeFMUState"},
    {"fmi2SetupExperiment", "fmi3EnterInitializationMode"},
    {"fmi2GetRealStatus", "fmi3DoStep"},
    {"fmi2FreeFMUstate", "fmi3FreeFMUState"},
    {"fmi2GetFMUstate", "fmi3GetFMUState"},
    {"fmi2SetFMUstate", "fmi3SetFMUState"},
    {"fmi2Instantiate", "fmi3InstantiateCoSimulation"},
    {"fmi2FreeInstance", "fmi3FreeInstance"},
    {"fmi2GetInteger", "fmi3GetInt32"},
    {"fmi2SetInteger", "fmi3SetInt32"},
    {"fmi2GetBoolean", "fmi3GetBoolean"},
    {"fmi2SetBoolean", "fmi3SetBoolean"},
    {"fmi2GetString", "fmi3GetString"},
    {"fmi2SetString", "fmi3SetString"},
    {"fmi2Terminate", "fmi3Terminate"},
    {"fmi2GetReal", "fmi3GetFloat64"},
    {"fmi2SetReal", "fmi3SetFloat64"},
    {"fmi2DoStep", "fmi3DoStep"},
    {"fmi2Reset", "fmi3Reset"},
    {"fmuType = fmi2CoSimulation", "fmi3InstantiateCoSimulation"},
    {"Real value reference", "Float64 value reference"},
    {"Integer value reference", "Int32 value reference"},
    {"GUID", "instantiationToken"},
};

static void rename_fmi2(const char *in, char *out, size_t n) {
    size_t o = 0;
    while (*in && o + 1 < n) {
        size_t r, done = 0;
        for (r = 0; r < sizeof RENAME / sizeof RENAME[0]; r++) {
            size_t lf = strlen(RENAME[r][0]);
            if (strncmp(in, RENAME[r][0], lf) == 0) {
                const char *t = RENAME[r][1];
                while (*t && o + 1 < n) out[o++] = *t++;
                in += lf;
                done = 1;
                break;
            }
        }
        if (!done) out[o++] = *in++;
    }
    out[o] = '\0';
}

/* The FMI 2.0 layer logs through this: forward to the FMI 3.0 callback, in FMI 3.0 terms. */
static void bridge_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                          fmi2String message, ...) {
    smc3_instance *a = (smc3_instance *)env;
    char buf[1024], out[1280];
    va_list ap;
    (void)name;
    if (!a || !a->lg.log) return;
    va_start(ap, message);
    vsnprintf(buf, sizeof buf, message, ap);
    va_end(ap);
    rename_fmi2(buf, out, sizeof out);
    a->lg.log(a->lg.env, (fmi3Status)status, category, out);
}

static fmi3Status st3(fmi2Status s) { return (fmi3Status)s; }

/* Per-joint blocks have a base value reference >= 100 that is a multiple of 100. Built with
 * SMCSPO_FMI3_SCALARS (the "--scalars" variant) there are no arrays: every variable is the FMI 2.0
 * scalar of the same value reference. */
#ifdef SMCSPO_FMI3_SCALARS
static int is_array(fmi3ValueReference vr) { (void)vr; return 0; }
#else
static int is_array(fmi3ValueReference vr) { return vr >= 100 && vr % 100 == 0 && vr != VR_TIME3; }
#endif

/* Expand FMI 3.0 value references into FMI 2.0 ones; returns the count or -1 (logged). */
static long expand(fmi3Instance inst, const char *fn, const fmi3ValueReference vr[], size_t nvr, size_t nv,
                   fmi2ValueReference out[]) {
    size_t k, m = 0;
    for (k = 0; k < nvr; k++) {
        if (is_array(vr[k])) {
            int j;
            if (m + SMCSPO_MAX_JOINTS > MAX_EXPAND) { fmi3_fail(inst, fn, "too many values in one call"); return -1; }
            for (j = 1; j <= SMCSPO_MAX_JOINTS; j++) out[m++] = vr[k] + (fmi3ValueReference)j;
        } else {
            if (m + 1 > MAX_EXPAND) { fmi3_fail(inst, fn, "too many values in one call"); return -1; }
            out[m++] = vr[k];
        }
    }
    if (m != nv) {
        fmi3_fail(inst, fn, "nValues = %zu, but the value references name %zu values (arrays have %d elements)",
                  nv, m, SMCSPO_MAX_JOINTS);
        return -1;
    }
    return (long)m;
}

fmi3Status fmi3SetDebugLogging(fmi3Instance inst, fmi3Boolean on, size_t n, const fmi3String cats[]) {
    smc3_instance *a = (smc3_instance *)inst;
    if (!a) return fmi3Error;
    return st3(fmi2SetDebugLogging(a->c2, on ? fmi2True : fmi2False, n, cats));
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                         fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference req[],
                                         size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    smc3_instance *a;
    fmi2CallbackFunctions cb;
    (void)earlyReturnAllowed; (void)req; (void)nreq; (void)upd;
    a = (smc3_instance *)calloc(1, sizeof *a);
    if (!a) return NULL;
    a->lg.env = env;
    a->lg.log = log;
    if (eventModeUsed) {
        fmi3_fail(a, "fmi3InstantiateCoSimulation", "event mode is not supported (hasEventMode = false)");
        free(a);
        return NULL;
    }
    cb.logger = bridge_logger;
    cb.allocateMemory = calloc;
    cb.freeMemory = free;
    cb.stepFinished = NULL;
    cb.componentEnvironment = a;
    a->c2 = fmi2Instantiate(name, fmi2CoSimulation, token, resources, &cb, visible ? fmi2True : fmi2False,
                            logging ? fmi2True : fmi2False);
    if (!a->c2) {
        free(a);
        return NULL;
    }
    return a;
}

void fmi3FreeInstance(fmi3Instance inst) {
    smc3_instance *a = (smc3_instance *)inst;
    if (!a) return;
    fmi2FreeInstance(a->c2);
    free(a);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance inst, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 tStart,
                                       fmi3Boolean stopDef, fmi3Float64 tStop) {
    smc3_instance *a = (smc3_instance *)inst;
    fmi2Status s;
    if (!a) return fmi3Error;
    s = fmi2SetupExperiment(a->c2, tolDef ? fmi2True : fmi2False, tol, tStart, stopDef ? fmi2True : fmi2False, tStop);
    if (s != fmi2OK) return st3(s);
    return st3(fmi2EnterInitializationMode(a->c2));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance inst) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2ExitInitializationMode(a->c2)) : fmi3Error;
}

fmi3Status fmi3EnterStepMode(fmi3Instance inst) {
    return fmi3_fail(inst, "fmi3EnterStepMode", "no event mode: step mode starts at fmi3ExitInitializationMode");
}

fmi3Status fmi3Terminate(fmi3Instance inst) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2Terminate(a->c2)) : fmi3Error;
}

fmi3Status fmi3Reset(fmi3Instance inst) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2Reset(a->c2)) : fmi3Error;
}

fmi3Status fmi3GetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv) {
    /* time (VR_TIME3) may come anywhere in the list, alone or with other variables. */
    smc3_instance *a = (smc3_instance *)inst;
    fmi2ValueReference vr2[MAX_EXPAND];
    fmi3ValueReference rest[MAX_EXPAND];
    fmi3Float64 vals[MAX_EXPAND], t = 0.0;
    size_t k, nrest = 0, m = 0, got = 0;
    long n2;
    fmi2Status s;
    if (!a) return fmi3Error;
    if (nvr > MAX_EXPAND) return fmi3_fail(inst, "fmi3GetFloat64", "too many values in one call");
    for (k = 0; k < nvr; k++)
        if (vr[k] != VR_TIME3) rest[nrest++] = vr[k];
    if (nv < nvr - nrest)
        return fmi3_fail(inst, "fmi3GetFloat64", "nValues = %zu, but the value references name more values", nv);
    if (nrest < nvr) {
        s = fmi2GetRealStatus(a->c2, fmi2LastSuccessfulTime, &t);
        if (s != fmi2OK) return st3(s);
    }
    if ((n2 = expand(inst, "fmi3GetFloat64", rest, nrest, nv - (nvr - nrest), vr2)) < 0) return fmi3Error;
    if (n2 > 0 && (s = fmi2GetReal(a->c2, vr2, (size_t)n2, vals)) != fmi2OK) return st3(s);
    for (k = 0; k < nvr; k++) {
        if (vr[k] == VR_TIME3) { v[m++] = t; continue; }
        if (is_array(vr[k])) {
            int j;
            for (j = 0; j < SMCSPO_MAX_JOINTS; j++) v[m++] = vals[got++];
        } else {
            v[m++] = vals[got++];
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv) {
    smc3_instance *a = (smc3_instance *)inst;
    fmi2ValueReference vr2[MAX_EXPAND];
    long m;
    size_t k;
    if (!a) return fmi3Error;
    for (k = 0; k < nvr; k++)
        if (vr[k] == VR_TIME3)
            return fmi3_fail(inst, "fmi3SetFloat64", "time (value reference %d) is the independent variable; "
                             "it cannot be set", VR_TIME3);
    if ((m = expand(inst, "fmi3SetFloat64", vr, nvr, nv, vr2)) < 0) return fmi3Error;
    return st3(fmi2SetReal(a->c2, vr2, (size_t)m, v));
}

fmi3Status fmi3GetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 v[], size_t nv) {
    smc3_instance *a = (smc3_instance *)inst;
    fmi2ValueReference vr2[MAX_EXPAND];
    long m;
    if (!a) return fmi3Error;
    if ((m = expand(inst, "fmi3GetInt32", vr, nvr, nv, vr2)) < 0) return fmi3Error;
    return st3(fmi2GetInteger(a->c2, vr2, (size_t)m, (fmi2Integer *)v));
}

fmi3Status fmi3SetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 v[], size_t nv) {
    smc3_instance *a = (smc3_instance *)inst;
    fmi2ValueReference vr2[MAX_EXPAND];
    long m;
    if (!a) return fmi3Error;
    if ((m = expand(inst, "fmi3SetInt32", vr, nvr, nv, vr2)) < 0) return fmi3Error;
    return st3(fmi2SetInteger(a->c2, vr2, (size_t)m, (const fmi2Integer *)v));
}

fmi3Status fmi3GetBoolean(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean v[], size_t nv) {
    smc3_instance *a = (smc3_instance *)inst;
    fmi2ValueReference vr2[MAX_EXPAND];
    fmi2Boolean b[MAX_EXPAND];
    long m, k;
    fmi2Status s;
    if (!a) return fmi3Error;
    if ((m = expand(inst, "fmi3GetBoolean", vr, nvr, nv, vr2)) < 0) return fmi3Error;
    s = fmi2GetBoolean(a->c2, vr2, (size_t)m, b);
    if (s == fmi2OK)
        for (k = 0; k < m; k++) v[k] = b[k] ? true : false;
    return st3(s);
}

fmi3Status fmi3SetBoolean(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr, const fmi3Boolean v[], size_t nv) {
    smc3_instance *a = (smc3_instance *)inst;
    fmi2ValueReference vr2[MAX_EXPAND];
    fmi2Boolean b[MAX_EXPAND];
    long m, k;
    if (!a) return fmi3Error;
    if ((m = expand(inst, "fmi3SetBoolean", vr, nvr, nv, vr2)) < 0) return fmi3Error;
    for (k = 0; k < m; k++) b[k] = v[k] ? fmi2True : fmi2False;
    return st3(fmi2SetBoolean(a->c2, vr2, (size_t)m, b));
}

fmi3Status fmi3DoStep(fmi3Instance inst, fmi3Float64 t, fmi3Float64 H, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    smc3_instance *a = (smc3_instance *)inst;
    fmi2Status s;
    if (!a) return fmi3Error;
    s = fmi2DoStep(a->c2, t, H, noSetPrior ? fmi2True : fmi2False);
    fmi3_plain_step_flags(eventHandlingNeeded, terminateSimulation, earlyReturn);
    if (lastSuccessfulTime) fmi2GetRealStatus(a->c2, fmi2LastSuccessfulTime, lastSuccessfulTime);
    return st3(s);
}

fmi3Status fmi3GetFMUState(fmi3Instance inst, fmi3FMUState *s) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2GetFMUstate(a->c2, (fmi2FMUstate *)s)) : fmi3Error;
}
fmi3Status fmi3SetFMUState(fmi3Instance inst, fmi3FMUState s) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2SetFMUstate(a->c2, (fmi2FMUstate)s)) : fmi3Error;
}
fmi3Status fmi3FreeFMUState(fmi3Instance inst, fmi3FMUState *s) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2FreeFMUstate(a->c2, (fmi2FMUstate *)s)) : fmi3Error;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance inst, fmi3FMUState s, size_t *size) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2SerializedFMUstateSize(a->c2, (fmi2FMUstate)s, size)) : fmi3Error;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance inst, fmi3FMUState s, fmi3Byte bytes[], size_t size) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2SerializeFMUstate(a->c2, (fmi2FMUstate)s, (fmi2Byte *)bytes, size)) : fmi3Error;
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance inst, const fmi3Byte bytes[], size_t size, fmi3FMUState *s) {
    smc3_instance *a = (smc3_instance *)inst;
    return a ? st3(fmi2DeSerializeFMUstate(a->c2, (const fmi2Byte *)bytes, size, (fmi2FMUstate *)s)) : fmi3Error;
}

#define FMI3_SUPPORTS_BOOLEAN
#include "fmi3_unsupported.inc"
