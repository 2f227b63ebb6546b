/* app_link.c - receive loop and framing for both modes (see docs/link-protocol.md). */
#include "app_link.h"

#include "board.h"

static link_parser_t rx;
static uint32_t seen_bad_crc;
static uint32_t seen_bad_length;
static uint32_t unknown_types;

void app_link_init(void)
{
    link_parser_init(&rx);
    seen_bad_crc = 0u;
    seen_bad_length = 0u;
    unknown_types = 0u;
}

void app_link_send(uint8_t type, const uint8_t *payload, uint8_t len)
{
    /* the bytes link_encode() would build, sent in three pieces without the frame copy */
    uint8_t head[4] = {LINK_SYNC0, LINK_SYNC1, type, len};
    uint8_t tail[2];
    uint16_t crc;
    if (len > LINK_MAX_PAYLOAD) {
        return;
    }
    crc = link_crc16_update(link_crc16(&head[2], 2u), payload, len);
    tail[0] = (uint8_t)(crc & 0xFFu);
    tail[1] = (uint8_t)(crc >> 8);
    uart_write(head, 4u);
    uart_write(payload, len);
    uart_write(tail, 2u);
}

void app_link_ack(uint8_t type)
{
    app_link_send(LINK_ACK, &type, 1u);
}

void app_link_nack(uint8_t code, uint8_t type)
{
    uint8_t p[LINK_LEN_NACK];
    p[0] = code;
    link_put_u16(&p[1], type);
    app_link_send(LINK_NACK, p, LINK_LEN_NACK);
}

void app_link_count_unknown(void)
{
    unknown_types++;
}

uint16_t app_link_rx_errors(void)
{
    uint32_t e = rx.bad_crc + rx.bad_length + unknown_types + uart_hw_errors();
    return e > 0xFFFFu ? (uint16_t)0xFFFFu : (uint16_t)e;
}

void app_link_poll(void)
{
    uint8_t b;
    link_frame_t f;
    while (uart_getc(&b)) {
        link_parser_push(&rx, b);
        while (link_parser_next(&rx, &f)) {
            app_on_frame(&f);
        }
        if (rx.bad_crc != seen_bad_crc) {
            seen_bad_crc = rx.bad_crc;
            app_link_nack(LINK_NACK_BAD_CRC, rx.last_bad_type);
        }
        if (rx.bad_length != seen_bad_length) {
            seen_bad_length = rx.bad_length;
            app_link_nack(LINK_NACK_BAD_LENGTH, rx.last_bad_type);
        }
    }
}
