/* CRC-8 SAE-J1850 and the rolling counter check (protocols/e2e.py, protocols/receiver.py). */
#include "e2e.h"

static uint8_t table[256];
static int table_ready;

static void make_table(void)
{
    unsigned byte, bit;
    for (byte = 0; byte < 256; byte++) {
        uint8_t crc = (uint8_t)byte;
        for (bit = 0; bit < 8; bit++)
            crc = (crc & 0x80u) ? (uint8_t)((crc << 1) ^ 0x1Du) : (uint8_t)(crc << 1);
        table[byte] = crc;
    }
    table_ready = 1;
}

uint8_t crc8_sae_j1850(const uint8_t *data, size_t len)
{
    uint8_t crc = 0xFFu;
    size_t i;
    if (!table_ready)
        make_table();
    for (i = 0; i < len; i++)
        crc = table[crc ^ data[i]];
    return (uint8_t)(crc ^ 0xFFu);
}

uint8_t e2e_frame_crc(uint32_t can_id, const uint8_t data[8])
{
    uint8_t buf[9];
    unsigned i;
    buf[0] = (uint8_t)(can_id & 0xFFu);
    buf[1] = (uint8_t)((can_id >> 8) & 0x07u);
    for (i = 0; i < 7; i++)
        buf[2 + i] = data[i];
    return crc8_sae_j1850(buf, sizeof buf);
}

void rx_counter_reset(rx_counter_t *c)
{
    c->last = -1;
    c->candidate = -1;
}

static unsigned delta_of(int last, unsigned value, unsigned bits)
{
    unsigned modulus = 1u << bits;
    return (value + modulus - (unsigned)last % modulus) % modulus;
}

counter_check_t rx_counter_check(rx_counter_t *c, unsigned value, unsigned bits,
                                 unsigned *delta_out)
{
    /* protocols/e2e.py check_counter; max delta = half the circle minus one */
    unsigned max_delta = (1u << bits) / 2u - 1u;
    unsigned delta = 0;
    counter_check_t out;
    if (c->last < 0) {
        out = COUNTER_FIRST;
    } else {
        delta = delta_of(c->last, value, bits);
        out = delta == 1 ? COUNTER_OK : delta == 0 ? COUNTER_REPEAT
            : delta <= max_delta ? COUNTER_GAP : COUNTER_JUMP;
    }
    if (delta_out)
        *delta_out = delta;
    if (out == COUNTER_REPEAT)
        return out;
    if (out == COUNTER_JUMP) {
        if (c->candidate >= 0 && delta_of(c->candidate, value, bits) == 1) {
            out = COUNTER_RESYNC;        /* the sender restarted */
        } else {
            c->candidate = (int)value;
            return out;
        }
    }
    c->last = (int)value;
    c->candidate = -1;
    return out;
}
