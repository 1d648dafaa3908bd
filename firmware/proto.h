/* proto.h: the serial protocol of ../shared/PROTOCOL.md on the device side:
 * line assembly, CRC-16/CCITT-FALSE, request parsing, responses and events,
 * and idempotent retransmission (the last seq and its full response line
 * are remembered), the session (nothing but HELLO is executed after a reset
 * until HELLO) and the latch kept across resets (latch.h). No <avr/...> headers: it compiles and is unit-tested on the host
 * against tests/vectors/protocol.txt, the vectors the Rust codec uses.
 *
 * The real-time byte 0x18 is acted on by the UART interrupt (motor_estop);
 * here it only discards a partial line. */
#ifndef PROTO_H
#define PROTO_H

#include <stdint.h>

#include "config.h"
#include "motor.h"

/* Error codes (PROTOCOL.md table). */
#define PROTO_E_CRC 1
#define PROTO_E_SYNTAX 2
#define PROTO_E_UNKNOWN 3
#define PROTO_E_RANGE 4
#define PROTO_E_BUSY 5
#define PROTO_E_ESTOP 6
#define PROTO_E_FAULT 7
#define PROTO_E_TOOLONG 8
#define PROTO_E_NOSESSION 9 /* pickcell: a request before HELLO after a reset */

/* The real-time emergency-stop byte (Ctrl-X). */
#define PROTO_ESTOP_BYTE 0x18

/* Verbs. */
typedef enum {
    PROTO_HELLO = 0,
    PROTO_PING,
    PROTO_MOVE,
    PROTO_STOP,
    PROTO_STATUS,
    PROTO_LED,
    PROTO_RESET,
    PROTO_VERB_COUNT
} proto_verb_t;

/* How a line parsed. */
typedef enum {
    PROTO_PARSE_OK = 0, /* req is filled in */
    PROTO_PARSE_NAK,    /* seq cannot be trusted: answer ! NAK <code> */
    PROTO_PARSE_ERR     /* seq is known (req->seq): answer @seq ERR <code> */
} proto_parse_t;

/* A parsed request. Arguments are clamped to +-PROTO_ARG_CLAMP so that an
 * absurd number is a RANGE error, never an overflow. */
#define PROTO_ARG_CLAMP 1000000L
#define PROTO_MAX_ARGS CONFIG_MOTORS
typedef struct {
    uint8_t seq;
    proto_verb_t verb;
    uint8_t nargs;
    int32_t args[PROTO_MAX_ARGS];
} proto_request_t;

/* Where lines go: one complete line including "*CRC\n". */
typedef void (*proto_emit_fn)(void *ctx, const char *line, uint8_t len);
/* The arm's LED. */
typedef void (*proto_led_fn)(void *ctx, uint8_t on);

typedef struct {
    char line[CONFIG_LINE_MAX]; /* bytes of the line being assembled, no '\r' */
    uint8_t len;
    uint8_t overlong;           /* discarding up to the next '\n' */
    uint8_t have_last;          /* last_seq / last_resp are valid */
    uint8_t last_seq;
    char last_resp[CONFIG_LINE_MAX + 1];
    uint8_t last_resp_len;
    uint8_t session;            /* HELLO seen since the reset */
    uint8_t latch_saved;        /* the latch byte as stored (latch.h) */
    motor_t *motor;
    proto_emit_fn emit;
    proto_led_fn led;
    void *ctx;
} proto_t;

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0). */
uint16_t proto_crc16(const char *data, uint16_t len);

/* Finish a frame: payload[0..len) followed by "*XXXX\n" written into out
 * (at least len + 6 bytes). Returns the frame length. */
uint8_t proto_frame(char *out, const char *payload, uint8_t len);

/* Check the CRC and parse one line (without '\n' and '\r'). */
proto_parse_t proto_parse(const char *line, uint8_t len, proto_request_t *req, uint8_t *code);

/* At boot, after motor_init: no session, nothing remembered, and the
 * latch kept across the reset (latch.h) restored into m. */
void proto_init(proto_t *p, motor_t *m, proto_emit_fn emit, proto_led_fn led, void *ctx);
/* Send the BOOT event, after a '\n' of its own (a line the reset cut off
 * ends there instead of swallowing the BOOT). */
void proto_boot(proto_t *p);
/* One received byte; a '\n' completes a line received at tick eol_tick
 * (the tick counter when the UART took the '\n'). */
void proto_feed(proto_t *p, uint8_t byte, uint16_t eol_tick);
/* Handle one complete line (without '\n'), as proto_feed does. */
void proto_line(proto_t *p, const char *line, uint8_t len, uint16_t eol_tick);
/* Send the events the motor logic has pending (ESTOP, FAULT, DONE), and
 * store the latch (latch.h) when it changed. Main loop only. */
void proto_poll(proto_t *p);

#endif
