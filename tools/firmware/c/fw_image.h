/* fw_image.h: the firmware image as the C firmware reads it: a section of int32 words (what is
 * flashed beside the code), written by `finhil.tools.firmware.cfirmware` from the JSON image and
 * sealed with a CRC-32 over every word before `crc32` (little-endian bytes). All members are
 * 32-bit, so the layout is the same on every target (no padding). */
#ifndef FW_IMAGE_H
#define FW_IMAGE_H

#include <stdint.h>

#define FW_N_STATES 12
#define FW_IMAGE_MAGIC 0x49574846 /* "FHWI" */
#define FW_IMAGE_VERSION 1

typedef struct {
    int32_t magic, version, rate_hz, update_delta;
    int32_t A[FW_N_STATES][FW_N_STATES], B[FW_N_STATES][2], C[2][FW_N_STATES], D[2][2];
    int32_t qA[FW_N_STATES], sB[FW_N_STATES], shift_C[2], sD[2];
    int32_t emax[2], limit[2], slew[2], trim[2], out_shift;
    /* the measured outputs: DBC message index, signal index, error multiplier and shift, and
     * the largest jump one period may show (counts) */
    int32_t out_msg[2], out_sig[2], out_mult[2], out_eshift[2], out_jump[2];
    /* FIN_STATUS signal indices (stern, rudder): angle, rate-limited, position-limited */
    int32_t fs_angle[2], fs_rate[2], fs_pos[2], fs_shift;
    int32_t sail_counts, trim_out[2];
    /* parameters (control periods; counts) */
    int32_t sensor_timeout, failsafe_hold, follow_tolerance, follow_periods, operator_timeout;
    int32_t step_budget_us;
    uint32_t json_crc32; /* the JSON image's own CRC, for the record */
    uint32_t crc32;
} fw_image_t;

extern const fw_image_t fw_image;

#endif
