/* fw_pitch.h: the pitch loop (issue 27), a port of finhil.firmware_sim.pitch_loop: the stern
 * command gains round((θ_raw − θ_ref)·mult / 2^shift), Q(cmd), within the fin's limit, θ_ref the
 * commands' steady pitch. The loop is
 * generated from the image (fw_pitch_table.c, finhil.tools.firmware.codegen_pitch); an image
 * without one generates present = 0 and the node runs as before. Integer-only, <stdint.h> only. */
#ifndef FW_PITCH_H
#define FW_PITCH_H

#include <stdint.h>

#define FW_PITCH_FRAC_BITS 16 /* pitch_loop.REFERENCE_FRAC_BITS: the applied θ_ref's */
#define FW_PITCH_QA 24        /* pitch_loop.REFERENCE_QA */

typedef struct {
    int32_t present;   /* 0: no pitch loop */
    int32_t fin;       /* the fin it moves (0 stern, 1 rudder) */
    int32_t msg, sig;  /* its DBC message and signal index */
    int32_t out_index; /* the measured output that is this signal, -1: none (its own sample) */
    int32_t jump;      /* the largest change one period may show (counts), as the outputs' */
    int32_t trim, mult, shift;
    /* θ_ref = trim + Σ round((command_j − ref_trim_j)·ref_mult_j / 2^ref_shift_j), θ counts */
    int32_t ref_trim[2], ref_mult[2], ref_shift[2];
    int32_t ref_weight; /* the applied θ_ref's lag: weight per period, Q(FW_PITCH_QA) */
} fw_pitch_t;

extern const fw_pitch_t fw_pitch;

#endif
