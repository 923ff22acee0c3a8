/* FMI-version-independent state and logic of the arm FMU (used by arm_fmi2.c and arm_fmi3.c).
 *
 * The FMU state is x = (q, qd). Each doStep of length H runs n_substeps
 * classical RK4 steps of H / n_substeps with the input torque held constant
 * (zero-order hold) and saturated at effort_limit (a limit <= 0 disables it). */
#ifndef ARM_CORE_H
#define ARM_CORE_H

#include <stddef.h>

#include "arm_dynamics.h"

typedef enum { ARM_ST_INSTANTIATED, ARM_ST_INIT, ARM_ST_STEP, ARM_ST_TERMINATED, ARM_ST_ERROR } arm_mode;

typedef struct {
    double r[ARM_N_REALS];   /* every Float64/Real variable, indexed by value reference */
    int n_substeps;
    double time;             /* s */
    arm_mode mode;
    int qdd_valid;           /* qdd outputs are computed lazily, on the first get after a change */
} arm_data;                  /* everything an FMU state snapshot holds */

/* Human-readable name of a life-cycle state, for error messages. */
const char *arm_core_mode_name(arm_mode m);

/* Start values (the modelDescription's), mode = instantiated. Until
 * initialization is left, the outputs follow the start values: q = q0,
 * qd = qd0, tau_applied = saturated tau (refreshed on every set), qdd from
 * them when read in initialization mode. */
void arm_core_defaults(arm_data *d);

/* 0 if value reference vr may be set now; else writes why into err. */
int arm_core_check_set(const arm_data *d, unsigned vr, double value, char *err, size_t n);

/* Set and return 0, or -1 with a message. Saturation is refreshed in step mode. */
int arm_core_set_real(arm_data *d, unsigned vr, double value, char *err, size_t n);

/* Life cycle; each returns -1 with a message when called in a wrong state. */
int arm_core_setup(arm_data *d, double t_start, char *err, size_t n);      /* instantiated only */
int arm_core_enter_init(arm_data *d, char *err, size_t n);                 /* instantiated -> init */
int arm_core_terminate(arm_data *d, char *err, size_t n);                  /* step -> terminated */
int arm_core_set_substeps(arm_data *d, int value, char *err, size_t n);    /* before exit_init */

/* Leave initialization: validate parameters, q = q0, qd = qd0, compute outputs. */
int arm_core_exit_init(arm_data *d, char *err, size_t n);

/* Make the qdd outputs current (they are computed only when read; in
 * initialization mode from q0, qd0 after validating the parameters). */
int arm_core_refresh_qdd(arm_data *d, char *err, size_t n);

/* One communication step [t, t + H]. */
int arm_core_do_step(arm_data *d, double t, double H, char *err, size_t n);

/* FMU state snapshots (fmi2GetFMUstate / fmi3GetFMUState ...): a heap copy of arm_data, serialized
 * as its bytes. Each int function returns 0, or -1 with a message. */
int arm_core_state_get(const arm_data *d, void **s, char *err, size_t n);   /* allocates *s when NULL */
void arm_core_state_set(arm_data *d, const void *s);
void arm_core_state_free(void **s);                                         /* *s = NULL */
size_t arm_core_state_size(void);
int arm_core_state_serialize(const void *s, void *bytes, size_t size, char *err, size_t n);
int arm_core_state_deserialize(const void *bytes, size_t size, void **s, char *err, size_t n);

#endif
