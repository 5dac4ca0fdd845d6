/* fw_feedforward.h: the turn feedforward (issue 31), a port of finhil.firmware_sim.feedforward:
 * fin offsets from a table over the speed log and the bearing rate (bilinear, integer weights,
 * round half up), slewed, added to the compensator's fin commands. The table is generated from
 * the image (fw_ff_table.c, finhil.tools.firmware.codegen_feedforward); an image without one
 * generates n_speed = 0 and every call here is a no-op. Integer-only, <stdint.h> only. */
#ifndef FW_FEEDFORWARD_H
#define FW_FEEDFORWARD_H

#include <stdint.h>

#define FW_FF_QW 12          /* weight bits: firmware_sim.schedule.QW */
#define FW_FF_RECIP_SHIFT 20 /* firmware_sim.schedule.RECIP_SHIFT */
#define FW_FF_MAX_BREAKS 64

typedef struct {
    int32_t n_speed; /* speed breakpoints; 0: no feedforward */
    int32_t speed_msg, speed_sig; /* the speed log's DBC message and signal index */
    int32_t speed_breaks[FW_FF_MAX_BREAKS];
    int64_t speed_recip[FW_FF_MAX_BREAKS];
    /* per fin (stern, rudder): its second axis, what it reads (1: the operator's command of
     * the first output; else the signal, through the measured output `out_index` when it is
     * one, -1 when not), its offsets (n_speed × n_ax, speed-major, Q(cmd)) and slew */
    int32_t n_ax[2], ax_msg[2], ax_sig[2], command[2], out_index[2];
    int32_t ax_breaks[2][FW_FF_MAX_BREAKS];
    int64_t ax_recip[2][FW_FF_MAX_BREAKS];
    const int32_t *table[2];
    int32_t slew[2], limit[2], out_shift;
} fw_ff_table_t;

extern const fw_ff_table_t fw_ff_table;

/* A decoded frame (message index, raw signal values): the signals the table reads are kept. */
void fw_ff_on_frame(int msg, const int64_t *raw);
/* A boot (power-on, an NMT reset): no input received yet (each reads 0, as app.py's fresh
 * sensor table at _boot) and no offset. */
void fw_ff_boot(void);
/* STANDBY, a re-arm: no offset (they build up again at their slew). */
void fw_ff_reset(void);
/* An ACTIVE step: out[i] = the integrator cmd[i] plus the slewed offset, limited, Q(out);
 * `command` the first output's command, `meas` the measured outputs (raw counts). */
void fw_ff_apply(const int32_t *cmd, int32_t command, const int32_t *meas, int32_t *out);

#endif
