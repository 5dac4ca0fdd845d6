/* fw_slcan.h: SLCAN (Lawicel ASCII) lines for a firmware whose CAN is a serial line: "tIIILDD..\r"
 * frames both ways, and the adapter commands python-can's slcan interface sends (answered
 * with "\r"). */
#ifndef FW_SLCAN_H
#define FW_SLCAN_H

#include <stdint.h>

#include "fw_app.h"

typedef struct {
    char line[40];
    uint32_t len;
    int open; /* 'O' received: the channel is open */
} fw_slcan_t;

/* Feed one received byte. Returns 1 with *f filled when a frame line ended, 2 when the channel
 * was just opened, 3 when a command line must be answered with "\r", 0 otherwise. */
int fw_slcan_feed(fw_slcan_t *s, uint8_t c, fw_frame_t *f);
/* The line for a frame; returns its length (at most 22 bytes). */
uint32_t fw_slcan_format(const fw_frame_t *f, char *out);

#endif
