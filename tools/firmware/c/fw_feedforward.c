/* fw_feedforward.c: see fw_feedforward.h; every rule is firmware_sim/feedforward.py's. */
#include "fw_feedforward.h"

static int32_t ff_speed;     /* the latest speed log (raw), 0 before any */
static int32_t ff_signal[2]; /* per fin: its axis signal's latest raw value, 0 before any */
static int64_t ff_offset[2]; /* the applied offsets, Q(cmd), within ±limit */

static int64_t ff_round_shift(int64_t acc, int32_t s)
{
    return (acc + ((int64_t)1 << (s - 1))) >> s;
}

/* schedule.fraction: the cell and the position in it (0 … 2^QW) of v, clamped to the grid */
static int32_t ff_fraction(const int32_t *b, const int64_t *recip, int32_t n, int32_t v,
                           int64_t *f)
{
    int32_t i = 0;
    int64_t d, x;
    if (n == 1) { *f = 0; return 0; }
    while (i < n - 2 && v >= b[i + 1]) ++i;
    d = (int64_t)b[i + 1] - b[i];
    x = (int64_t)v - b[i];
    if (x < 0) x = 0;
    if (x > d) x = d;
    *f = (x * recip[i]) >> FW_FF_RECIP_SHIFT;
    return i;
}

/* schedule.blend: the bilinear blend of four corners, round half up (|acc| < 2^57) */
static int64_t ff_blend(int64_t c00, int64_t c01, int64_t c10, int64_t c11, int64_t fs,
                        int64_t fr)
{
    int64_t w = (int64_t)1 << FW_FF_QW, gs = w - fs, gr = w - fr;
    int64_t acc = c00 * gs * gr + c01 * gs * fr + c10 * fs * gr + c11 * fs * fr;
    return ff_round_shift(acc, 2 * FW_FF_QW);
}

void fw_ff_on_frame(int msg, const int64_t *raw)
{
    const fw_ff_table_t *t = &fw_ff_table;
    int i;
    if (t->n_speed == 0) return;
    if (msg == t->speed_msg) ff_speed = (int32_t)raw[t->speed_sig];
    for (i = 0; i < 2; ++i)
        if (msg == t->ax_msg[i]) ff_signal[i] = (int32_t)raw[t->ax_sig[i]];
}

void fw_ff_reset(void)
{
    ff_offset[0] = ff_offset[1] = 0;
}

void fw_ff_boot(void)
{
    ff_speed = 0;
    ff_signal[0] = ff_signal[1] = 0;
    fw_ff_reset();
}

void fw_ff_apply(const int32_t *cmd, int32_t command, const int32_t *meas, int32_t *out)
{
    const fw_ff_table_t *t = &fw_ff_table;
    int i;
    if (t->n_speed == 0) return;
    for (i = 0; i < 2; ++i) {
        int64_t fs, fr, target, d, v;
        int32_t nr = t->n_ax[i];
        int32_t x = t->command[i] ? command
                    : t->out_index[i] >= 0 ? meas[t->out_index[i]] : ff_signal[i];
        int32_t is = ff_fraction(t->speed_breaks, t->speed_recip, t->n_speed, ff_speed, &fs);
        int32_t ir = ff_fraction(t->ax_breaks[i], t->ax_recip[i], nr, x, &fr);
        int32_t js = is + 1 < t->n_speed ? is + 1 : t->n_speed - 1;
        int32_t jr = ir + 1 < nr ? ir + 1 : nr - 1;
        const int32_t *tab = t->table[i];
        target = ff_blend(tab[is * nr + ir], tab[is * nr + jr], tab[js * nr + ir],
                          tab[js * nr + jr], fs, fr);
        d = target - ff_offset[i];
        ff_offset[i] += d > t->slew[i] ? t->slew[i] : d < -t->slew[i] ? -t->slew[i] : d;
        v = (int64_t)cmd[i] + ff_offset[i];
        if (v > t->limit[i]) v = t->limit[i];
        if (v < -t->limit[i]) v = -t->limit[i];
        out[i] = (int32_t)ff_round_shift(v, t->out_shift);
    }
}
