/*
 * Value references and start values of the controller FMU.
 *
 * This header is the single source of truth: fmu/controller_model.py
 * reads these #defines to write modelDescription.xml (names, units and
 * descriptions live there). Scalars have VR < 100; the per-joint variable
 * "name[j]" (j = 1 .. SMCSPO_MAX_JOINTS) has VR = VR_NAME + j.
 */
#ifndef SMCSPO_VR_H
#define SMCSPO_VR_H

/* printf format of the GUID, with SMCSPO_MAX_JOINTS; bump the prefix when the interface changes. */
#define SMCSPO_GUID_FORMAT "{5e0c3a54-7d1b-4b8e-a1f4-c0de5b%06x}"

/* scalar parameters */
#define VR_N_JOINTS 1          /* Integer */
#define VR_DT 2                /* Real */
#define VR_ES_ENABLED 3        /* Boolean */
#define VR_ES_MODE 4           /* Integer, codes: 1 per_joint, 2 shared */
#define VR_SHARED_COST_JOINT 5 /* Integer */
#define VR_H 6
#define VR_OMEGA 7
#define VR_OMEGA_UNIT 8        /* Integer, codes: 1 rad_per_sample, 2 hz */
#define VR_ALPHA 9
#define VR_GAMMA 10
#define VR_COST 11             /* Integer, codes: 1 es, 2 ie, 3 ise, 4 tise */
#define VR_COST_UNIT 12        /* Integer, codes: 1 rad, 2 deg */
#define VR_W1 13
#define VR_W2 14
#define VR_W3 15
#define VR_WINDOW_SAMPLES 16   /* Integer */
#define VR_LAMBDA_START 17
#define VR_T_START 18
#define VR_FADE_START 19
#define VR_FADE_END 20
#define VR_ES_UPDATE 21        /* Integer, codes: 1 sample, 2 cycle */
#define VR_CYCLE_SAMPLES 22    /* Integer */
#define VR_CYCLE_OFFSET 23     /* Integer */
#define VR_CYCLE_TARGET 24
#define VR_CYCLE_SETTLE 25
#define VR_CYCLE_REARM 26

/* per-joint inputs (Real) */
#define VR_Q 100
#define VR_QD 200
#define VR_Q_REF 300
#define VR_QD_REF 400
#define VR_QDD_REF 500

/* per-joint parameters (Real) */
#define VR_J 1100
#define VR_B 1200
#define VR_EPS_O 1300
#define VR_EPS_C 1400
#define VR_TAU_MAX 1500
#define VR_LAMBDA_D_INI 1600
#define VR_LAMBDA_MIN 1700
#define VR_LAMBDA_MAX 1800

/* per-joint outputs (Real, except saturated: Boolean) */
#define VR_TAU 2100
#define VR_TAU_CMD 2200
#define VR_SATURATED 2300
#define VR_LAMBDA_D 2400
#define VR_LAMBDA_HAT 2500
#define VR_COST_J 2600
#define VR_COST_HP 2700
#define VR_XHAT1 2800
#define VR_XHAT2 2900
#define VR_XHAT3 3000
#define VR_PSI_HAT 3100
#define VR_S_HAT 3200

/* start values */
#define SMCSPO_START_DT 0.002
#define SMCSPO_START_J 1.0
#define SMCSPO_START_B 0.0
#define SMCSPO_START_EPS_O 0.1
#define SMCSPO_START_EPS_C 0.1
#define SMCSPO_START_TAU_MAX 1.0e6 /* N.m; effectively no limit (the Python default is inf) */
#define SMCSPO_START_LAMBDA_D_INI 10.0
#define SMCSPO_START_LAMBDA_MIN 1.0
#define SMCSPO_START_LAMBDA_MAX 200.0
#define SMCSPO_START_ES_ENABLED 1
#define SMCSPO_START_COST 4 /* tise (47), as the Python default */
#define SMCSPO_START_H 0.5
#define SMCSPO_START_OMEGA 0.4
#define SMCSPO_START_ALPHA 0.5
#define SMCSPO_START_GAMMA 500.0
#define SMCSPO_START_W1 0.1
#define SMCSPO_START_W2 0.8
#define SMCSPO_START_W3 0.1
#define SMCSPO_START_LAMBDA_START 0.0 /* 1/s: no start-up schedule (the paper's start) */
#define SMCSPO_START_T_START 1.0
#define SMCSPO_START_FADE_START 0.0
#define SMCSPO_START_FADE_END 0.0 /* s: no dither fade (the paper) */
#define SMCSPO_START_CYCLE_TARGET 0.0 /* no freeze */
#define SMCSPO_START_CYCLE_SETTLE 0.0 /* no freeze when settled */
#define SMCSPO_START_CYCLE_REARM 0.25 /* re-arm at a 25 % cost rise (the Python default) */

#endif
