/* fw_slcan.c: SLCAN lines (see fw_slcan.h). */
#include "fw_slcan.h"

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    return -1;
}

static int parse(const char *l, uint32_t len, fw_frame_t *f)
{
    uint32_t i, n;
    int v;
    if (len < 5u || (l[0] != 't' && l[0] != 'r')) return 0;
    f->id = 0;
    for (i = 1; i < 4u; ++i) {
        if ((v = hexval(l[i])) < 0) return 0;
        f->id = (f->id << 4) | (uint32_t)v;
    }
    if ((v = hexval(l[4])) < 0 || v > 8) return 0;
    f->dlc = (uint8_t)v;
    f->ext = 0;
    f->rtr = l[0] == 'r';
    n = f->rtr ? 0u : f->dlc;
    if (len != 5u + 2u * n) return 0;
    for (i = 0; i < 8u; ++i) f->data[i] = 0;
    for (i = 0; i < n; ++i) {
        int hi = hexval(l[5 + 2 * i]), lo = hexval(l[6 + 2 * i]);
        if (hi < 0 || lo < 0) return 0;
        f->data[i] = (uint8_t)(hi * 16 + lo);
    }
    return 1;
}

int fw_slcan_feed(fw_slcan_t *s, uint8_t c, fw_frame_t *f)
{
    if (c == '\r' || c == '\n') {
        uint32_t len = s->len;
        s->len = 0;
        if (len == 0u) return 0;
        if (s->line[0] == 't' || s->line[0] == 'r') return parse(s->line, len, f);
        if (s->line[0] == 'O' || s->line[0] == 'L') {
            int was = s->open;
            s->open = 1;
            return was ? 3 : 2;
        }
        if (s->line[0] == 'C') s->open = 0;
        return 3;
    }
    if (s->len < sizeof(s->line)) s->line[s->len++] = (char)c; /* longer: refused at its end */
    return 0;
}

uint32_t fw_slcan_format(const fw_frame_t *f, char *out)
{
    static const char hex[] = "0123456789ABCDEF";
    uint32_t n = 0, i;
    out[n++] = 't';
    out[n++] = hex[(f->id >> 8) & 0xFu];
    out[n++] = hex[(f->id >> 4) & 0xFu];
    out[n++] = hex[f->id & 0xFu];
    out[n++] = hex[f->dlc & 0xFu];
    for (i = 0; i < f->dlc; ++i) {
        out[n++] = hex[f->data[i] >> 4];
        out[n++] = hex[f->data[i] & 0xFu];
    }
    out[n++] = '\r';
    return n;
}
