/* fw_app.c: the fin-controller application and node (see fw_app.h); every rule is the Python
 * firmware's, in the same order, so that the back-to-back tests find the same frames. */
#include "fw_app.h"
#include "fw_feedforward.h"
#include "fw_pitch.h"

typedef char fw_check_arithmetic_shift[((-(int64_t)3) >> 1) == -2 ? 1 : -1];

#define INT32_SAT ((int64_t)2147483647)
#define BIT(b) (1u << (b))
#define FW_FOLLOW_MOTION_DIVISOR 10 /* app.py FOLLOW_MOTION_DIVISOR */

/* ------------------------------------------------------------------ CRC-32 */
uint32_t fw_crc32(const uint8_t *p, uint32_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    uint32_t i;
    int k;
    for (i = 0; i < n; ++i) {
        crc ^= p[i];
        for (k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return crc ^ 0xFFFFFFFFu;
}

int fw_image_valid(const fw_image_t *img)
{
    if (img->magic != FW_IMAGE_MAGIC || img->version != FW_IMAGE_VERSION) return 0;
    return fw_crc32((const uint8_t *)img, (uint32_t)(sizeof(*img) - 4u)) == img->crc32;
}

/* ------------------------------------------------------------------ arithmetic */
static int64_t round_shift(int64_t acc, int32_t s)
{
    if (s <= 0) return acc * ((int64_t)1 << -s);
    return (acc + ((int64_t)1 << (s - 1))) >> s;
}

static int64_t iabs64(int64_t v) { return v < 0 ? -v : v; }

/* ------------------------------------------------------------------ the compensator */
static void comp_reset(fw_comp_t *c, const fw_image_t *img, const int32_t *cmd)
{
    int i;
    for (i = 0; i < FW_N_STATES; ++i) c->z[i] = 0;
    for (i = 0; i < 2; ++i) {
        int32_t v = cmd ? cmd[i] : img->trim[i];
        if (v > img->limit[i]) v = img->limit[i];
        if (v < -img->limit[i]) v = -img->limit[i];
        c->cmd[i] = v;
    }
}

static void comp_clear(fw_comp_t *c, const fw_image_t *img)
{
    int i;
    c->state_saturated = 0;
    for (i = 0; i < 2; ++i) {
        c->rate_limited[i] = c->position_limited[i] = c->windup_held[i] = 0;
        c->error_clamped[i] = 0;
    }
    comp_reset(c, img, 0);
}

static void comp_step(fw_comp_t *c, const fw_image_t *img, const fw_coef_t *k, int32_t e0,
                      int32_t e1, int32_t out[2])
{
    int32_t e[2];
    int32_t znew[FW_N_STATES];
    int i, j;
    e[0] = e0;
    e[1] = e1;
    for (i = 0; i < 2; ++i) {
        if (e[i] > img->emax[i]) { e[i] = img->emax[i]; c->error_clamped[i]++; }
        else if (e[i] < -img->emax[i]) { e[i] = -img->emax[i]; c->error_clamped[i]++; }
    }
    for (i = 0; i < 2; ++i) { /* integrator increments, anti-windup, limits */
        int64_t acc = 0, de = 0, delta, v;
        for (j = 0; j < FW_N_STATES; ++j)
            if (k->C[i][j]) acc += (int64_t)k->C[i][j] * c->z[j];
        for (j = 0; j < 2; ++j)
            if (k->D[i][j]) de += (int64_t)k->D[i][j] * e[j];
        acc += de * ((int64_t)1 << img->sD[i]);
        delta = round_shift(acc, img->shift_C[i]);
        if (delta > img->slew[i]) { delta = img->slew[i]; c->rate_limited[i]++; }
        else if (delta < -img->slew[i]) { delta = -img->slew[i]; c->rate_limited[i]++; }
        if ((delta > 0 && c->cmd[i] >= img->limit[i]) ||
            (delta < 0 && c->cmd[i] <= -img->limit[i])) {
            delta = 0;
            c->windup_held[i]++;
        }
        v = (int64_t)c->cmd[i] + delta;
        if (v > img->limit[i]) { v = img->limit[i]; c->position_limited[i]++; }
        else if (v < -img->limit[i]) { v = -img->limit[i]; c->position_limited[i]++; }
        c->cmd[i] = (int32_t)v;
    }
    for (i = 0; i < FW_N_STATES; ++i) { /* state update */
        int64_t acc = 0, be = 0, v;
        for (j = 0; j < FW_N_STATES; ++j)
            if (k->A[i][j]) acc += (int64_t)k->A[i][j] * c->z[j];
        for (j = 0; j < 2; ++j)
            if (k->B[i][j]) be += (int64_t)k->B[i][j] * e[j];
        acc += be * ((int64_t)1 << img->sB[i]);
        v = round_shift(acc, img->qA[i]);
        if (img->update_delta) v += c->z[i];
        if (v > INT32_SAT) { v = INT32_SAT; c->state_saturated++; }
        else if (v < -INT32_SAT) { v = -INT32_SAT; c->state_saturated++; }
        znew[i] = (int32_t)v;
    }
    for (i = 0; i < FW_N_STATES; ++i) c->z[i] = znew[i];
    for (i = 0; i < 2; ++i) out[i] = (int32_t)round_shift(c->cmd[i], img->out_shift);
}

/* ------------------------------------------------------------------ frames out */
static void send_msg(fw_node_t *n, int m, int64_t *raw)
{
    const fw_msg_t *msg = &fw_msgs[m];
    fw_frame_t f;
    if (msg->counter >= 0 && raw[msg->counter] < 0) { /* the alive counter: next value */
        n->tx_counter[m] = (n->tx_counter[m] + 1) % ((int64_t)1 << msg->counter_bits);
        raw[msg->counter] = n->tx_counter[m];
    } else if (msg->counter >= 0) {
        n->tx_counter[m] = raw[msg->counter];
    }
    if (msg->crc >= 0) raw[msg->crc] = 0;
    f.id = msg->id;
    f.dlc = msg->dlc;
    f.ext = 0;
    f.rtr = 0;
    fw_pack(msg, raw, f.data);
    if (msg->crc >= 0) f.data[0] = fw_e2e_crc(msg->id, f.data, msg->dlc);
    n->send(n->ctx, &f);
}

static void send_heartbeat(fw_node_t *n, int64_t nmt)
{
    int64_t raw[1];
    raw[FW_SIG_HB_FIRMWARE_NMTSTATE] = nmt;
    send_msg(n, FW_MSG_HB_FIRMWARE, raw);
}

static int64_t nmt_of(int state)
{
    switch (state) {
    case FW_STANDBY: return FW_VAL_HB_FIRMWARE_NMTSTATE_PRE_OPERATIONAL;
    case FW_ACTIVE: return FW_VAL_HB_FIRMWARE_NMTSTATE_OPERATIONAL;
    case FW_FAILSAFE: return FW_VAL_HB_FIRMWARE_NMTSTATE_STOPPED;
    default: return FW_VAL_HB_FIRMWARE_NMTSTATE_BOOT_UP;
    }
}

static void send_status(fw_node_t *n)
{
    int64_t raw[FW_FW_STATUS_NSIG];
    const fw_comp_t *c = &n->comp;
    int ok = n->img != 0;
    raw[FW_SIG_FW_STATUS_CRC] = 0;
    raw[FW_SIG_FW_STATUS_COUNTER] = -1;
    raw[FW_SIG_FW_STATUS_STATE] = n->state;
    raw[FW_SIG_FW_STATUS_FAULTS] = n->faults % FW_MOD_FW_STATUS_FAULTS;
    raw[FW_SIG_FW_STATUS_SATSTATE] = ok ? c->state_saturated % FW_MOD_FW_STATUS_SATSTATE : 0;
    raw[FW_SIG_FW_STATUS_SATRATE] =
        ok ? (c->rate_limited[0] + c->rate_limited[1]) % FW_MOD_FW_STATUS_SATRATE : 0;
    raw[FW_SIG_FW_STATUS_SATPOS] =
        ok ? (c->position_limited[0] + c->position_limited[1]) % FW_MOD_FW_STATUS_SATPOS : 0;
    raw[FW_SIG_FW_STATUS_STEPTIMEUS] = n->last_step_us < FW_MOD_FW_STATUS_STEPTIMEUS
        ? n->last_step_us : FW_MOD_FW_STATUS_STEPTIMEUS - 1;
    send_msg(n, FW_MSG_FW_STATUS, raw);
}

/* ------------------------------------------------------------------ the gain schedule */
#if FW_SCHED_NSETS
#define SCHED_QW 12          /* firmware_sim/schedule.py QW */
#define SCHED_RECIP_SHIFT 20 /* and RECIP_SHIFT */
#include "fw_sched_kernels.h"

int fw_sched_valid(void)
{
    return fw_crc32((const uint8_t *)&fw_sched_image,
                    (uint32_t)(sizeof(fw_sched_image) - 4u)) == fw_sched_image.crc32;
}

static void sched_use(fw_sched_t *s, int32_t set)
{
    s->k.A = (const int32_t (*)[FW_N_STATES])fw_sched_image.A[set];
    s->k.B = (const int32_t (*)[2])fw_sched_image.B[set];
    s->k.C = (const int32_t (*)[FW_N_STATES])fw_sched_image.C[set];
    s->k.D = (const int32_t (*)[2])fw_sched_image.D[set];
}

/* ScheduledCompensator.__init__: the default set, no blend, no sample */
static void sched_init(fw_sched_t *s)
{
    int i;
    s->active = fw_sched_image.default_set;
    s->switches = 0;
    for (i = 0; i < 4; ++i) s->cell[i] = -1;
    s->have[0] = s->have[1] = 0;
    sched_use(s, s->active);
}

#define SCHED_BLEND(M, I, J) \
    (s->M[I][J] = sched_blend(SI->M[k00][I][J], SI->M[k01][I][J], SI->M[k10][I][J], \
                              SI->M[k11][I][J], w))

/* schedule.blended_set: the cell's four corner sets blended at (fs, fr) into s->A..D */
static void sched_blend_set(fw_sched_t *s, int32_t is, int32_t ir, int32_t fs, int32_t fr)
{
    const fw_sched_image_t *SI = &fw_sched_image;
    int32_t js = is + 1 < FW_SCHED_NS ? is + 1 : FW_SCHED_NS - 1;
    int32_t jr = ir + 1 < FW_SCHED_NR ? ir + 1 : FW_SCHED_NR - 1;
    int32_t k00 = is * FW_SCHED_NR + ir, k01 = is * FW_SCHED_NR + jr;
    int32_t k10 = js * FW_SCHED_NR + ir, k11 = js * FW_SCHED_NR + jr;
    int64_t w[4];
    int i, j;
    sched_weights(fs, fr, w);
    for (i = 0; i < FW_N_STATES; ++i) {
        for (j = 0; j < FW_N_STATES; ++j) SCHED_BLEND(A, i, j);
        for (j = 0; j < 2; ++j) SCHED_BLEND(B, i, j);
    }
    for (i = 0; i < 2; ++i) {
        for (j = 0; j < FW_N_STATES; ++j) SCHED_BLEND(C, i, j);
        for (j = 0; j < 2; ++j) SCHED_BLEND(D, i, j);
    }
    s->k.A = (const int32_t (*)[FW_N_STATES])s->A;
    s->k.B = (const int32_t (*)[2])s->B;
    s->k.C = (const int32_t (*)[FW_N_STATES])s->C;
    s->k.D = (const int32_t (*)[2])s->D;
}

/* a received frame's scheduling variables that are no measured output (app.py keeps every
 * signal it receives; a measured output's sample is the one the jump check kept) */
static void sched_on_frame(fw_node_t *n, int m, const int64_t *raw)
{
    int a;
    for (a = 0; a < 2; ++a) {
        if (fw_sched_image.axis_out[a] >= 0 || fw_sched_image.axis_msg[a] != m) continue;
        n->sched.raw[a] = (int32_t)raw[fw_sched_image.axis_sig[a]];
        n->sched.have[a] = 1;
    }
}

/* app.py _schedule and ScheduledCompensator.schedule: the set for this period from the latest
 * speed and bearing rate (raw counts); a variable never received keeps the set in use */
static void sched_update(fw_node_t *n)
{
    const fw_sched_image_t *SI = &fw_sched_image;
    fw_sched_t *s = &n->sched;
    int32_t v[2];
    int a;
    for (a = 0; a < 2; ++a) {
        int32_t o = SI->axis_out[a];
        if (o >= 0 ? !n->have_meas[o] : !s->have[a]) return;
        v[a] = o >= 0 ? n->meas[o] : s->raw[a];
    }
    if (!SI->interpolate) {
        int32_t cs = s->active / FW_SCHED_NR, cr = s->active % FW_SCHED_NR;
        int32_t k = sched_region(SI->speed_edges, FW_SCHED_NS, SI->hyst[0], v[0], cs)
                        * FW_SCHED_NR
                    + sched_region(SI->rate_edges, FW_SCHED_NR, SI->hyst[1], v[1], cr);
        if (k != s->active) {
            s->active = k;
            s->switches++;
            sched_use(s, k);
        }
    } else {
        int32_t is, ir, fs, fr;
        sched_fraction(SI->speed_breaks, SI->speed_recip_lo, SI->speed_recip_hi, FW_SCHED_NS,
                       v[0], &is, &fs);
        sched_fraction(SI->rate_breaks, SI->rate_recip_lo, SI->rate_recip_hi, FW_SCHED_NR, v[1],
                       &ir, &fr);
        if (is == s->cell[0] && ir == s->cell[1] && fs == s->cell[2] && fr == s->cell[3]) return;
        s->cell[0] = is; s->cell[1] = ir; s->cell[2] = fs; s->cell[3] = fr;
        sched_blend_set(s, is, ir, fs, fr);
    }
}

/* FW_SCHED: ScheduledCompensator.report */
static void send_sched(fw_node_t *n)
{
    int64_t raw[FW_FW_SCHED_NSIG];
    const fw_sched_t *s = &n->sched;
    int interp = fw_sched_image.interpolate != 0;
    raw[FW_SIG_FW_SCHED_CRC] = 0;
    raw[FW_SIG_FW_SCHED_COUNTER] = -1;
    raw[FW_SIG_FW_SCHED_MODE] = interp;
    raw[FW_SIG_FW_SCHED_SET] = (interp && s->cell[0] >= 0) ? s->cell[0] * FW_SCHED_NR + s->cell[1]
                                                          : s->active;
    raw[FW_SIG_FW_SCHED_SPEEDFRAC] = (interp && s->cell[0] >= 0) ? s->cell[2] : 0;
    raw[FW_SIG_FW_SCHED_RATEFRAC] = (interp && s->cell[0] >= 0) ? s->cell[3] : 0;
    raw[FW_SIG_FW_SCHED_SWITCHES] = interp ? 0 : s->switches % FW_MOD_FW_SCHED_SWITCHES;
    send_msg(n, FW_MSG_FW_SCHED, raw);
}
#endif

/* ------------------------------------------------------------------ the application */
static void app_boot(fw_node_t *n, int64_t tick)
{
    int i;
    for (i = 0; i < 2; ++i) {
        n->have_meas[i] = n->have_cand[i] = 0;
        n->follow_bad[i] = 0;
        n->command[i] = 0;
    }
    n->have_pitch = n->have_pitch_cand = 0; /* the pitch loop's sample (app.py _boot) */
    n->have_follow_prev[0] = n->have_follow_prev[1] = 0;
    n->pitch_off = n->pitch_ref = 0;
    n->implausible_now = 0;
    n->follow_good = 0;
    n->have_status = 0;
    n->command_tick = tick;
    n->pilot_lost = 0;
    n->held = 0;
    n->have_last_good = 0;
    n->hold_left = 0;
    n->tick = tick;
    fw_ff_boot(); /* the feedforward's inputs are gone with the RAM (app.py _boot) */
    if (n->img == 0) {
        n->faults |= BIT(FW_F_IMAGE_INVALID);
        return;
    }
    comp_clear(&n->comp, n->img);
#if FW_SCHED_NSETS
    sched_init(&n->sched);
#endif
    n->state = FW_STANDBY;
}

static void app_set_command(fw_node_t *n, const int32_t *counts, int64_t tick);
static void app_arm(fw_node_t *n);

/* OP_CMD before SYNC `tick` (app.py _on_command): arm or disarm, then the command or the hold;
 * a command for another period or in another mode is refused and counted. */
static void app_on_command(fw_node_t *n, const int64_t *raw, int64_t tick)
{
    int32_t counts[2];
    if (raw[FW_SIG_OP_CMD_TICK] != tick % FW_MOD_OP_CMD_TICK ||
        raw[FW_SIG_OP_CMD_MODE] != FW_VAL_OP_CMD_MODE_MANUAL) {
        n->refused++;
        return;
    }
    if (raw[FW_SIG_OP_CMD_ARM] == FW_VAL_OP_CMD_ARM_ARM) {
        app_arm(n);
    } else if (raw[FW_SIG_OP_CMD_ARM] == FW_VAL_OP_CMD_ARM_DISARM) {
        if (n->state == FW_ACTIVE || n->state == FW_FAILSAFE) n->state = FW_STANDBY;
    }
    n->held = raw[FW_SIG_OP_CMD_HOLD] != 0;
    counts[0] = n->held ? 0 : (int32_t)raw[FW_SIG_OP_CMD_CMD0];
    counts[1] = n->held ? 0 : (int32_t)raw[FW_SIG_OP_CMD_CMD1];
    app_set_command(n, counts, tick);
}

/* OP_PARAM (app.py _on_param): a parameter within its range (the DBC's ParamRanges, in
 * fw_wire.h), else refused and counted. */
static void app_on_param(fw_node_t *n, const int64_t *raw)
{
    static const int64_t lo[FW_N_PARAMS] = FW_PARAM_LO;
    static const int64_t hi[FW_N_PARAMS] = FW_PARAM_HI;
    int64_t i = raw[FW_SIG_OP_PARAM_INDEX];
    int64_t v = raw[FW_SIG_OP_PARAM_VALUE];
    if (i < 0 || i >= FW_N_PARAMS || v < lo[i] || v > hi[i]) {
        n->refused++;
        return;
    }
    switch (i) {
    case FW_PARAM_SENSOR_TIMEOUT: n->sensor_timeout = (int32_t)v; break;
    case FW_PARAM_FAILSAFE_HOLD: n->failsafe_hold = (int32_t)v; break;
    case FW_PARAM_FOLLOW_PERIODS: n->follow_periods = (int32_t)v; break;
    case FW_PARAM_FOLLOW_TOLERANCE: n->follow_tolerance = (int32_t)v; break;
    case FW_PARAM_COMMAND_TIMEOUT: n->operator_timeout = (int32_t)v; break;
    default: break;
    }
}

/* A sample of a watched signal (a measured output, the pitch loop's): taken, or refused when it
 * jumps more than `jump` from the last one (the last stays and is not fresh) unless the previous
 * period's refused sample agrees with it (the value really moved) — app.py's on_frame. */
static void app_take(fw_node_t *n, int32_t v, int64_t tick, int32_t jump, int32_t *meas,
                     int64_t *meas_tick, int *have_meas, int32_t *cand, int64_t *cand_tick,
                     int *have_cand)
{
    int had_cand = *have_cand;
    int32_t cv = *cand;
    int64_t ct = *cand_tick;
    int stale = (n->faults & BIT(FW_F_SENSOR_STALE)) != 0;
    *have_cand = 0;
    if (*have_meas && !stale && iabs64((int64_t)v - *meas) > jump &&
        !(had_cand && ct == tick - 1 && iabs64((int64_t)v - cv) <= jump)) {
        n->implausible++;
        n->implausible_now = 1;
        *cand = v;
        *cand_tick = tick;
        *have_cand = 1;
        return;
    }
    *meas = v;
    *meas_tick = tick;
    *have_meas = 1;
}

/* θ_ref for the commands in force (θ counts, pitch_loop.reference). */
static int64_t pitch_reference(const int32_t *command)
{
    int64_t ref = fw_pitch.trim;
    int j;
    for (j = 0; j < 2; ++j)
        ref += round_shift(((int64_t)command[j] - fw_pitch.ref_trim[j]) * fw_pitch.ref_mult[j],
                           fw_pitch.ref_shift[j]);
    return ref;
}

/* The pitch loop's offset (Q(cmd)) at its signal's latest sample and the applied θ_ref, within
 * the fin's limit; no sample yet: 0 (pitch_loop.offset). */
static int64_t pitch_offset(const fw_node_t *n)
{
    const fw_image_t *img = n->img;
    int64_t raw, v, lim = img->limit[fw_pitch.fin];
    int have = fw_pitch.out_index >= 0 ? n->have_meas[fw_pitch.out_index] : n->have_pitch;
    if (!have) return 0;
    raw = fw_pitch.out_index >= 0 ? n->meas[fw_pitch.out_index] : n->pitch_meas;
    v = round_shift((raw - round_shift(n->pitch_ref, FW_PITCH_FRAC_BITS)) * fw_pitch.mult,
                    fw_pitch.shift);
    return v > lim ? lim : v < -lim ? -lim : v;
}

/* Fin i's last command before the feedforward (Q(cmd)): its integrator, plus the pitch loop's
 * offset on the loop's fin (app.py _commanded). */
static int64_t app_commanded(const fw_node_t *n, int i)
{
    int64_t c = n->comp.cmd[i], lim = n->img->limit[i];
    if (!fw_pitch.present || i != fw_pitch.fin) return c;
    c += n->pitch_off;
    return c > lim ? lim : c < -lim ? -lim : c;
}

static void app_on_frame(fw_node_t *n, int m, const int64_t *raw, int64_t tick)
{
    const fw_image_t *img = n->img;
    int k;
    if (m == FW_MSG_FIN_STATUS) {
        for (k = 0; k < FW_FIN_STATUS_NSIG; ++k) n->status[k] = raw[k];
        n->have_status = 1;
        return;
    }
    if (m == FW_MSG_OP_PARAM) {
        app_on_param(n, raw);
        return;
    }
    fw_ff_on_frame(m, raw); /* the turn feedforward's speed log (fw_feedforward.h) */
    if (img == 0) return;
    if (m == FW_MSG_OP_CMD) {
        app_on_command(n, raw, tick);
        return;
    }
    for (k = 0; k < 2; ++k) {
        if (img->out_msg[k] != m) continue;
        app_take(n, (int32_t)raw[img->out_sig[k]], tick, img->out_jump[k], &n->meas[k],
                 &n->meas_tick[k], &n->have_meas[k], &n->cand[k], &n->cand_tick[k],
                 &n->have_cand[k]);
    }
    if (fw_pitch.present && fw_pitch.out_index < 0 && fw_pitch.msg == m)
        app_take(n, (int32_t)raw[fw_pitch.sig], tick, fw_pitch.jump, &n->pitch_meas,
                 &n->pitch_tick, &n->have_pitch, &n->pitch_cand, &n->pitch_cand_tick,
                 &n->have_pitch_cand);
#if FW_SCHED_NSETS
    sched_on_frame(n, m, raw);
#endif
}

static void app_set_command(fw_node_t *n, const int32_t *counts, int64_t tick)
{
    n->command[0] = counts[0];
    n->command[1] = counts[1];
    n->command_tick = tick;
    if (n->pilot_lost) {
        n->pilot_lost = 0;
        n->faults &= ~BIT(FW_F_OPERATOR_LOST);
    }
}

static void app_arm(fw_node_t *n)
{
    int32_t act[2];
    const fw_image_t *img = n->img;
    if (n->state == FW_BOOT || img == 0 || n->state == FW_ACTIVE) return;
    if (fw_pitch.present) {
        static const int32_t zero[2] = {0, 0};
        n->pitch_ref = pitch_reference((n->pilot_lost || n->held) ? zero : n->command)
                       * ((int64_t)1 << FW_PITCH_FRAC_BITS);
        n->pitch_off = pitch_offset(n);
    }
    if (n->have_status) {
        act[0] = (int32_t)(n->status[img->fs_angle[0]] * ((int64_t)1 << img->fs_shift));
        act[1] = (int32_t)(n->status[img->fs_angle[1]] * ((int64_t)1 << img->fs_shift));
    } else { /* nothing better known than trim */
        act[0] = img->trim[0];
        act[1] = img->trim[1];
    }
    if (fw_pitch.present) { /* bumpless: the integrator is the fin less the loop's offset */
        int64_t v = (int64_t)act[fw_pitch.fin] - n->pitch_off;
        int64_t lim = img->limit[fw_pitch.fin];
        act[fw_pitch.fin] = (int32_t)(v > lim ? lim : v < -lim ? -lim : v);
    }
    if (n->have_status || fw_pitch.present) {
        comp_reset(&n->comp, img, act);
    } else {
        comp_reset(&n->comp, img, 0);
    }
    n->state = FW_ACTIVE;
}

static void app_check_following(fw_node_t *n)
{
    const fw_image_t *img = n->img;
    int i;
    if (!n->have_status || n->state != FW_ACTIVE) {
        n->follow_bad[0] = n->follow_bad[1] = 0;
        n->have_follow_prev[0] = n->have_follow_prev[1] = 0;
        return;
    }
    for (i = 0; i < 2; ++i) {
        int64_t gap, angle = n->status[img->fs_angle[i]], prev = n->follow_prev[i];
        int64_t motion = (img->slew[i] >> img->fs_shift) / FW_FOLLOW_MOTION_DIVISOR;
        int had_prev = n->have_follow_prev[i], moving;
        n->follow_prev[i] = angle;
        n->have_follow_prev[i] = 1;
        if (n->status[img->fs_rate[i]] || n->status[img->fs_pos[i]]) {
            n->follow_bad[i] = 0;
            continue;
        }
        /* moving toward the command by a tenth of the servo's rate limit or more (app.py) */
        gap = (app_commanded(n, i) >> img->fs_shift) - angle;
        moving = had_prev && (angle - prev) * (gap > 0 ? 1 : -1) >= (motion > 1 ? motion : 1);
        n->follow_bad[i] = iabs64(gap) > n->follow_tolerance && !moving ? n->follow_bad[i] + 1 : 0;
        if (n->follow_bad[i] == n->follow_periods) n->faults |= BIT(FW_F_FIN_NOT_FOLLOWING);
    }
    if (n->faults & BIT(FW_F_FIN_NOT_FOLLOWING)) {
        n->follow_good = (n->follow_bad[0] == 0 && n->follow_bad[1] == 0) ? n->follow_good + 1 : 0;
        if (n->follow_good >= n->follow_periods) {
            n->faults &= ~BIT(FW_F_FIN_NOT_FOLLOWING);
            n->follow_good = 0;
        }
    }
}

/* One period: 1 and out[] when FIN_CMD is to be sent. */
static int app_on_sync(fw_node_t *n, int64_t tick, int32_t out[2])
{
    const fw_image_t *img = n->img;
    int64_t t0 = n->now_ns ? n->now_ns() : 0;
    uint32_t c0 = n->cycles ? n->cycles() : 0;
    int stale;
    int k;
    const int32_t *command;
    static const int32_t zero[2] = {0, 0};
    n->tick = tick;
    if (img == 0) return 0;
    stale = !n->have_meas[0] || !n->have_meas[1];
    if (fw_pitch.present && fw_pitch.out_index < 0 && !n->have_pitch) stale = 1;
    if (!stale) {
        int64_t oldest = n->meas_tick[0] < n->meas_tick[1] ? n->meas_tick[0] : n->meas_tick[1];
        if (fw_pitch.present && fw_pitch.out_index < 0 && n->pitch_tick < oldest)
            oldest = n->pitch_tick;
        stale = tick - oldest > n->sensor_timeout;
    }
    if (stale) n->faults |= BIT(FW_F_SENSOR_STALE);
    else n->faults &= ~BIT(FW_F_SENSOR_STALE);
    if (n->implausible_now) {
        n->faults |= BIT(FW_F_SENSOR_IMPLAUSIBLE);
        n->implausible_now = 0;
    } else {
        n->faults &= ~BIT(FW_F_SENSOR_IMPLAUSIBLE);
    }
    if (n->state == FW_ACTIVE && stale) {
        n->state = FW_FAILSAFE;
        n->hold_left = n->failsafe_hold;
    }
    if (!n->pilot_lost && tick - n->command_tick > n->operator_timeout) {
        n->pilot_lost = 1;
        n->command[0] = n->command[1] = 0;
    }
    if (n->pilot_lost || n->held) n->faults |= BIT(FW_F_OPERATOR_LOST);
    else n->faults &= ~BIT(FW_F_OPERATOR_LOST);
    command = (n->pilot_lost || n->held) ? zero : n->command;
    app_check_following(n);
    if (n->state == FW_ACTIVE) {
        int32_t e[2];
        for (k = 0; k < 2; ++k)
            e[k] = (int32_t)round_shift(((int64_t)command[k] - n->meas[k]) * img->out_mult[k],
                                        img->out_eshift[k]);
#if FW_SCHED_NSETS
        sched_update(n);
        comp_step(&n->comp, img, &n->sched.k, e[0], e[1], out);
#else
        {
            fw_coef_t coef;
            coef.A = img->A; coef.B = img->B; coef.C = img->C; coef.D = img->D;
            comp_step(&n->comp, img, &coef, e[0], e[1], out);
        }
#endif
        {
            int32_t base[2];
            base[0] = n->comp.cmd[0];
            base[1] = n->comp.cmd[1];
            if (fw_pitch.present) { /* the pitch loop (fw_pitch.h) */
                int64_t d = pitch_reference(command) * ((int64_t)1 << FW_PITCH_FRAC_BITS)
                            - n->pitch_ref;
                n->pitch_ref += round_shift(d * fw_pitch.ref_weight, FW_PITCH_QA);
                n->pitch_off = pitch_offset(n);
                base[fw_pitch.fin] = (int32_t)app_commanded(n, fw_pitch.fin);
                for (k = 0; k < 2; ++k) out[k] = (int32_t)round_shift(base[k], img->out_shift);
            }
            fw_ff_apply(base, command[0], n->meas, out); /* the turn feedforward */
        }
        n->last_good[0] = out[0];
        n->last_good[1] = out[1];
        n->have_last_good = 1;
    } else if (n->state == FW_FAILSAFE) {
        if (n->hold_left > 0 && n->have_last_good) {
            n->hold_left--;
            out[0] = n->last_good[0];
            out[1] = n->last_good[1];
        } else {
            out[0] = img->trim_out[0];
            out[1] = img->trim_out[1];
        }
    } else { /* STANDBY: fins at trim, compensator held */
        comp_reset(&n->comp, img, 0);
        n->pitch_off = 0;
        fw_ff_reset();
        out[0] = img->trim_out[0];
        out[1] = img->trim_out[1];
    }
    n->steps++;
    n->last_step_cycles = n->cycles ? (n->cycles() - c0) & 0xFFFFFFu : 0;
    n->last_step_us = n->now_ns ? (uint32_t)((n->now_ns() - t0) / 1000) : 0;
    if (n->last_step_us > (uint32_t)img->step_budget_us) {
        n->deadline_misses++;
        n->faults |= BIT(FW_F_DEADLINE_MISS);
    }
    return 1;
}

/* ------------------------------------------------------------------ the node */
void fw_node_init(fw_node_t *n, const fw_image_t *img, fw_send_fn send, void *ctx)
{
    int m;
    uint8_t *p = (uint8_t *)n;
    uint32_t i;
    for (i = 0; i < sizeof(*n); ++i) p[i] = 0;
    n->img = (img != 0 && fw_image_valid(img)) ? img : 0;
#if FW_SCHED_NSETS
    if (!fw_sched_valid()) n->img = 0; /* the gain sets are sealed as the image is */
#endif
    if (n->img != 0) {
        n->sensor_timeout = n->img->sensor_timeout;
        n->failsafe_hold = n->img->failsafe_hold;
        n->follow_tolerance = n->img->follow_tolerance;
        n->follow_periods = n->img->follow_periods;
        n->operator_timeout = n->img->operator_timeout;
    }
    n->send = send;
    n->ctx = ctx;
    for (m = 0; m < FW_N_MSGS; ++m) {
        n->last_counter[m] = -1;
        n->tx_counter[m] = -1;
    }
    n->state = FW_BOOT;
    app_boot(n, 0);
}

void fw_node_boot_up(fw_node_t *n) { send_heartbeat(n, FW_VAL_HB_FIRMWARE_NMTSTATE_BOOT_UP); }

/* The decoder (bus/codec.Decoder with the firmware's accept list): the message index, or -1
 * when the frame is rejected or not for this node. */
static int decode(fw_node_t *n, const fw_frame_t *f, int64_t *raw)
{
    int m = fw_msg_index(f->id);
    const fw_msg_t *msg;
    int k;
    if (f->rtr || m < 0 || f->ext) { n->rejected++; return -1; }
    msg = &fw_msgs[m];
    if (!msg->firmware_reads) return -1;
    if (f->dlc != msg->dlc) { n->rejected++; return -1; }
    if (msg->crc >= 0 && f->data[0] != fw_e2e_crc(msg->id, f->data, msg->dlc)) {
        n->rejected++;
        return -1;
    }
    fw_unpack(msg, f->data, raw);
    if (msg->counter >= 0) {
        int64_t c = raw[msg->counter];
        int64_t last = n->last_counter[m];
        n->last_counter[m] = c;
        if (last >= 0) {
            int64_t mod = (int64_t)1 << msg->counter_bits;
            int64_t delta = ((c - last) % mod + mod) % mod;
            if (delta == 0 || delta > msg->max_delta) { n->rejected++; return -1; }
        }
    }
    for (k = 0; k < msg->nsig; ++k) {
        const fw_sig_t *s = &msg->sig[k];
        if (s->checked && (raw[k] < s->lo || raw[k] > s->hi)) { n->rejected++; return -1; }
    }
    return m;
}

int fw_node_handle(fw_node_t *n, const fw_frame_t *f)
{
    int64_t raw[FW_MAX_SIGS];
    int32_t out[2];
    uint32_t i;
    int m = decode(n, f, raw);
    if (m < 0) return 0;
    if (m == FW_MSG_NMT) {
        if (raw[FW_SIG_NMT_COMMAND] == FW_VAL_NMT_COMMAND_RESET_NODE &&
            (raw[FW_SIG_NMT_NODEID] == 0 || raw[FW_SIG_NMT_NODEID] == FW_NODE_ID)) {
            n->reset_pending = 1; /* at the next SYNC's tick */
            n->n_pending = 0;     /* what arrived before it is gone with the RAM */
        }
        return 0;
    }
    if (m != FW_MSG_SYNC) {
        if (n->n_pending < sizeof(n->pending) / sizeof(n->pending[0])) n->pending[n->n_pending++] = *f;
        return 0;
    }
    n->tick = raw[FW_SIG_SYNC_TICK];
    if (n->reset_pending) {
        n->reset_pending = 0;
        n->resets++;
        n->state = FW_BOOT;
        n->faults = 0;
        app_boot(n, n->tick);
        send_heartbeat(n, FW_VAL_HB_FIRMWARE_NMTSTATE_BOOT_UP);
    }
    for (i = 0; i < n->n_pending; ++i) { /* decoded again: the counters were checked on arrival */
        const fw_frame_t *p = &n->pending[i];
        int pm = fw_msg_index(p->id);
        int64_t praw[FW_MAX_SIGS];
        fw_unpack(&fw_msgs[pm], p->data, praw);
        app_on_frame(n, pm, praw, n->tick);
    }
    n->n_pending = 0;
    n->syncs++;
    {
        int send_cmd = app_on_sync(n, n->tick, out);
        send_status(n);
        if (n->cycles) {
            int64_t praw[FW_FW_PERF_NSIG];
            praw[FW_SIG_FW_PERF_CRC] = 0;
            praw[FW_SIG_FW_PERF_COUNTER] = -1;
            praw[FW_SIG_FW_PERF_STEPCYCLES] = n->last_step_cycles;
            send_msg(n, FW_MSG_FW_PERF, praw);
        }
#if FW_SCHED_NSETS
        if (n->img) send_sched(n);
#endif
        if (n->tick % (n->img ? n->img->rate_hz : 1) == 0) send_heartbeat(n, nmt_of(n->state));
        if (send_cmd) {
            int64_t craw[FW_FIN_CMD_NSIG];
            craw[FW_SIG_FIN_CMD_CRC] = 0;
            craw[FW_SIG_FIN_CMD_TICK] = n->tick % FW_MOD_FIN_CMD_TICK;
            craw[FW_SIG_FIN_CMD_STERN] = out[0];
            craw[FW_SIG_FIN_CMD_RUDDER] = out[1];
            craw[FW_SIG_FIN_CMD_SAIL] = n->img->sail_counts;
            send_msg(n, FW_MSG_FIN_CMD, craw);
        }
    }
    return 1;
}

void fw_node_sync_lost(fw_node_t *n)
{
    n->faults |= BIT(FW_F_SENSOR_STALE);
    if (n->state == FW_ACTIVE && n->img != 0) {
        n->state = FW_FAILSAFE;
        n->hold_left = n->failsafe_hold;
    }
    send_status(n);
    send_heartbeat(n, nmt_of(n->state));
}
