/* fw_app.h: the fin-controller firmware in C, a port of finhil.firmware_sim (app.py, node.py,
 * compensator.py): one step per SYNC, the same states, failsafes and bumpless arming, frames
 * checked and built from tables generated from the DBC (fw_dbc.h, and its wire facts in
 * fw_wire.h), the compensator's
 * coefficients and the parameters from a CRC-sealed image section (fw_image.h).
 * Integer-only, no dynamic allocation, nothing from the C library but <stdint.h>. */
#ifndef FW_APP_H
#define FW_APP_H

#include <stdint.h>

#include "fw_dbc.h"
#include "fw_image.h"
#include "fw_wire.h"
#include "fw_sched.h"

/* FW_STATUS.State and the FW_STATUS.Faults bits: the DBC's (fw_wire.h, generated) */
enum {
    FW_BOOT = FW_VAL_FW_STATUS_STATE_BOOT, FW_STANDBY = FW_VAL_FW_STATUS_STATE_STANDBY,
    FW_ACTIVE = FW_VAL_FW_STATUS_STATE_ACTIVE, FW_FAILSAFE = FW_VAL_FW_STATUS_STATE_FAILSAFE
};
enum {
    FW_F_SENSOR_STALE = FW_BIT_FW_STATUS_FAULTS_SENSOR_STALE,
    FW_F_FIN_NOT_FOLLOWING = FW_BIT_FW_STATUS_FAULTS_FIN_NOT_FOLLOWING,
    FW_F_OPERATOR_LOST = FW_BIT_FW_STATUS_FAULTS_OPERATOR_LOST,
    FW_F_DEADLINE_MISS = FW_BIT_FW_STATUS_FAULTS_DEADLINE_MISS,
    FW_F_IMAGE_INVALID = FW_BIT_FW_STATUS_FAULTS_IMAGE_INVALID,
    FW_F_SENSOR_IMPLAUSIBLE = FW_BIT_FW_STATUS_FAULTS_SENSOR_IMPLAUSIBLE
};

typedef struct {
    uint32_t id;
    uint8_t dlc;
    uint8_t ext;
    uint8_t rtr;
    uint8_t data[8];
} fw_frame_t;

typedef struct {
    int32_t z[FW_N_STATES];
    int32_t cmd[2];
    uint32_t state_saturated, rate_limited[2], position_limited[2], windup_held[2];
    uint32_t error_clamped[2];
} fw_comp_t;

/* the coefficients a step uses: the image's, or a scheduled image's set or blend */
typedef struct {
    const int32_t (*A)[FW_N_STATES];
    const int32_t (*B)[2];
    const int32_t (*C)[FW_N_STATES];
    const int32_t (*D)[2];
} fw_coef_t;

#if FW_SCHED_NSETS
/* a scheduled image's scheduler (firmware_sim/schedule.py ScheduledCompensator) */
typedef struct {
    int32_t active;    /* the set in use (switch) */
    uint32_t switches;
    int32_t cell[4];   /* the blend in use (interpolate): cell indices and fractions, -1: none */
    int32_t raw[2];    /* a scheduling variable that is no measured output: its last sample */
    int have[2];
    fw_coef_t k;
    int32_t A[FW_N_STATES][FW_N_STATES], B[FW_N_STATES][2], C[2][FW_N_STATES], D[2][2];
} fw_sched_t;
#endif

typedef void (*fw_send_fn)(void *ctx, const fw_frame_t *f);

typedef struct {
    const fw_image_t *img; /* NULL: the image failed its CRC (BOOT, IMAGE_INVALID) */
    fw_send_fn send;
    void *ctx;
    int64_t (*now_ns)(void);   /* step timer for StepTimeUs; NULL: 0 (lockstep) */
    uint32_t (*cycles)(void);  /* a 24-bit up-counting cycle counter for FW_PERF; NULL: none */
    /* node */
    int64_t tick;
    uint32_t syncs, resets;
    int reset_pending;
    fw_frame_t pending[32];
    uint32_t n_pending;
    int64_t last_counter[FW_N_MSGS]; /* the decoder's E2E counters (-1: none yet) */
    int64_t tx_counter[FW_N_MSGS];
    uint32_t rejected;
    /* application */
    int state;
    uint32_t faults;
    int32_t meas[2];
    int64_t meas_tick[2];
    int have_meas[2];
    int32_t cand[2];
    int64_t cand_tick[2];
    int have_cand[2];
    /* the pitch loop's signal when no measured output is it (fw_pitch.h), and its offset in
     * the last command sent (Q(cmd)) */
    int32_t pitch_meas, pitch_cand;
    int64_t pitch_tick, pitch_cand_tick;
    int have_pitch, have_pitch_cand;
    int64_t pitch_off, pitch_ref; /* the offset, Q(cmd); the applied θ_ref, Q(FRAC) θ counts */
    int implausible_now;
    uint32_t implausible;
    int32_t follow_good, follow_bad[2];
    int64_t follow_prev[2]; /* FIN_STATUS angles last period (the fin's motion) */
    int have_follow_prev[2];
    int have_status;
    int64_t status[FW_FIN_STATUS_NSIG];
    int32_t command[2];
    int64_t command_tick;
    int pilot_lost;
    int held; /* OP_CMD.Hold: the command computer's failsafe holds */
    /* the parameters OP_PARAM may change: the image's values at power-on */
    int32_t sensor_timeout, failsafe_hold, follow_tolerance, follow_periods, operator_timeout;
    uint32_t refused; /* operator input refused by the firmware's own checks */
    int have_last_good;
    int32_t last_good[2];
    int32_t hold_left;
    fw_comp_t comp;
#if FW_SCHED_NSETS
    fw_sched_t sched;
#endif
    uint32_t steps, deadline_misses, last_step_us, last_step_cycles;
} fw_node_t;

/* CRC-32 (IEEE, zlib's) of n bytes. */
uint32_t fw_crc32(const uint8_t *p, uint32_t n);
/* 1 when the image section's magic, version and CRC hold. */
int fw_image_valid(const fw_image_t *img);
#if FW_SCHED_NSETS
/* 1 when the gain sets' section's CRC holds. */
int fw_sched_valid(void);
#endif

void fw_node_init(fw_node_t *n, const fw_image_t *img, fw_send_fn send, void *ctx);
/* CANopen boot-up: the heartbeat with NMT state 0. */
void fw_node_boot_up(fw_node_t *n);
/* One received frame; 1 when it was SYNC and the step ran. */
int fw_node_handle(fw_node_t *n, const fw_frame_t *f);
/* No SYNC for the watchdog time: FAILSAFE, FW_STATUS and heartbeat (real time only). */
void fw_node_sync_lost(fw_node_t *n);

#endif
