/* fw_can.c: packing, unpacking and the E2E CRC over the tables fw_dbc.c generates from the DBC
 * (little-endian integer signals, as bus/codec.py packs them). */
#include "fw_dbc.h"

int fw_msg_index(uint32_t id)
{
    int m;
    for (m = 0; m < FW_N_MSGS; ++m)
        if (fw_msgs[m].id == id) return m;
    return -1;
}

static uint64_t mask(uint8_t length)
{
    return length >= 64 ? ~(uint64_t)0 : (((uint64_t)1 << length) - 1u);
}

void fw_unpack(const fw_msg_t *msg, const uint8_t *data, int64_t *raw)
{
    uint64_t word = 0;
    int i;
    for (i = msg->dlc - 1; i >= 0; --i) word = (word << 8) | data[i];
    for (i = 0; i < msg->nsig; ++i) {
        const fw_sig_t *s = &msg->sig[i];
        uint64_t v = (word >> s->start) & mask(s->length);
        if (s->is_signed && ((v >> (s->length - 1u)) & 1u))
            raw[i] = (int64_t)v - (int64_t)((uint64_t)1 << s->length);
        else
            raw[i] = (int64_t)v;
    }
}

void fw_pack(const fw_msg_t *msg, const int64_t *raw, uint8_t *data)
{
    uint64_t word = 0;
    int i;
    for (i = 0; i < msg->nsig; ++i) {
        const fw_sig_t *s = &msg->sig[i];
        word |= ((uint64_t)raw[i] & mask(s->length)) << s->start;
    }
    for (i = 0; i < 8; ++i) {
        data[i] = i < msg->dlc ? (uint8_t)(word & 0xFFu) : 0u;
        word >>= 8;
    }
}

/* AUTOSAR CRC8-H2F (poly 0x2F, init 0xFF, xor-out 0xFF) over the ID (2 bytes, little-endian)
 * and data[1..dlc-1]. */
static uint8_t crc8_byte(uint8_t crc, uint8_t b)
{
    int k;
    crc ^= b;
    for (k = 0; k < 8; ++k) crc = (crc & 0x80u) ? (uint8_t)((crc << 1) ^ 0x2Fu) : (uint8_t)(crc << 1);
    return crc;
}

uint8_t fw_e2e_crc(uint32_t id, const uint8_t *data, uint8_t dlc)
{
    uint8_t crc = 0xFFu;
    uint8_t i;
    crc = crc8_byte(crc, (uint8_t)(id & 0xFFu));
    crc = crc8_byte(crc, (uint8_t)((id >> 8) & 0xFFu));
    for (i = 1; i < dlc; ++i) crc = crc8_byte(crc, data[i]);
    return (uint8_t)(crc ^ 0xFFu);
}
