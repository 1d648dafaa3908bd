/* proto.c: device side of the serial protocol (see proto.h). */
#include "proto.h"

#include <string.h>

#include "latch.h"

static const char *const verb_names[PROTO_VERB_COUNT] = {
    "HELLO", "PING", "MOVE", "STOP", "STATUS", "LED", "RESET"};
static const uint8_t verb_nargs[PROTO_VERB_COUNT] = {0, 0, CONFIG_MOTORS, 0, 0, 1, 0};
static const char *const error_names[10] = {
    "", "CRC", "SYNTAX", "UNKNOWN", "RANGE", "BUSY", "ESTOP", "FAULT", "TOOLONG", "NOSESSION"};
static const char *const state_names[4] = {"IDLE", "MOVING", "ESTOP", "FAULT"};
static const char *const why_names[4] = {"OK", "STOPPED", "WATCHDOG", "ESTOP"};
static const char hex_digits[] = "0123456789ABCDEF";

uint16_t proto_crc16(const char *data, uint16_t len)
{
    uint16_t crc = 0xFFFF;
    uint16_t i;
    uint8_t b;
    for (i = 0; i < len; i++) {
        crc ^= (uint16_t)((uint8_t)data[i]) << 8;
        for (b = 0; b < 8; b++) {
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

uint8_t proto_frame(char *out, const char *payload, uint8_t len)
{
    uint16_t crc = proto_crc16(payload, len);
    if (out != payload) {
        memmove(out, payload, len);
    }
    out[len++] = '*';
    out[len++] = hex_digits[(crc >> 12) & 0xF];
    out[len++] = hex_digits[(crc >> 8) & 0xF];
    out[len++] = hex_digits[(crc >> 4) & 0xF];
    out[len++] = hex_digits[crc & 0xF];
    out[len++] = '\n';
    return len;
}

/* --- a tiny line builder (no printf: it costs flash on the AVR) --- */
typedef struct {
    char buf[CONFIG_LINE_MAX + 1];
    uint8_t len;
} builder_t;

static void put_str(builder_t *b, const char *s)
{
    while (*s && b->len < CONFIG_LINE_MAX - 6) {
        b->buf[b->len++] = *s++;
    }
}

static void put_int(builder_t *b, int32_t v)
{
    char tmp[12];
    uint8_t n = 0;
    uint32_t u;
    if (v < 0) {
        put_str(b, "-");
        u = (uint32_t)(-(v + 1)) + 1u;
    } else {
        u = (uint32_t)v;
    }
    do {
        tmp[n++] = (char)('0' + (u % 10u));
        u /= 10u;
    } while (u && n < sizeof tmp);
    while (n && b->len < CONFIG_LINE_MAX - 6) {
        b->buf[b->len++] = tmp[--n];
    }
}

static void put_sp_int(builder_t *b, int32_t v)
{
    put_str(b, " ");
    put_int(b, v);
}

static void send(proto_t *p, builder_t *b)
{
    uint8_t n = proto_frame(b->buf, b->buf, b->len);
    p->emit(p->ctx, b->buf, n);
}

/* Send a response to request seq and remember it for retransmission. */
static void respond(proto_t *p, uint8_t seq, builder_t *b, uint8_t remember)
{
    uint8_t n = proto_frame(b->buf, b->buf, b->len);
    if (remember) {
        memcpy(p->last_resp, b->buf, n);
        p->last_resp_len = n;
        p->last_seq = seq;
        p->have_last = 1;
    }
    p->emit(p->ctx, b->buf, n);
}

static void begin_response(builder_t *b, uint8_t seq)
{
    b->len = 0;
    put_str(b, "@");
    put_int(b, seq);
}

static void send_nak(proto_t *p, uint8_t code)
{
    builder_t b;
    b.len = 0;
    put_str(&b, "! NAK");
    put_sp_int(&b, code);
    put_str(&b, " ");
    put_str(&b, error_names[code]);
    send(p, &b);
}

/* --- parsing --- */

static uint8_t is_digit(char c)
{
    return (uint8_t)(c >= '0' && c <= '9');
}

static int8_t hex_value(char c)
{
    if (c >= '0' && c <= '9') {
        return (int8_t)(c - '0');
    }
    if (c >= 'A' && c <= 'F') {
        return (int8_t)(c - 'A' + 10);
    }
    return -1;
}

/* Parse a number filling all of s[0..len): "0", or an optional '-' (when
 * sign_ok) and digits without a leading zero; "-0" is malformed. The value
 * is clamped to +-PROTO_ARG_CLAMP. Returns 0 when malformed. */
static uint8_t parse_num(const char *s, uint8_t len, uint8_t sign_ok, int32_t *out)
{
    uint8_t i = 0;
    uint8_t neg = 0;
    int32_t v = 0;
    if (len && s[0] == '-' && sign_ok) {
        neg = 1;
        i = 1;
    }
    if (i >= len || !is_digit(s[i]) || (s[i] == '0' && (len - i > 1 || neg))) {
        return 0;
    }
    for (; i < len; i++) {
        if (!is_digit(s[i])) {
            return 0;
        }
        if (v < PROTO_ARG_CLAMP) {
            v = v * 10 + (s[i] - '0');
        }
        if (v > PROTO_ARG_CLAMP) {
            v = PROTO_ARG_CLAMP;
        }
    }
    *out = neg ? -v : v;
    return 1;
}

/* Index of the first c in s[from..len), or len. */
static uint8_t find(const char *s, uint8_t from, uint8_t len, char c)
{
    while (from < len && s[from] != c) {
        from++;
    }
    return from;
}

proto_parse_t proto_parse(const char *line, uint8_t len, proto_request_t *req, uint8_t *code)
{
    uint16_t crc = 0;
    uint8_t i;
    uint8_t star;
    uint8_t pos;
    uint8_t start;
    uint8_t vlen;
    int32_t seq;
    proto_verb_t v;

    req->nargs = 0;
    req->seq = 0;
    req->verb = PROTO_VERB_COUNT;
    /* CRC: split at the first '*'; exactly 4 upper-case hex digits after. */
    star = find(line, 0, len, '*');
    if (star >= len || len - star - 1 != 4) {
        *code = PROTO_E_CRC;
        return PROTO_PARSE_NAK;
    }
    for (i = 0; i < 4; i++) {
        int8_t h = hex_value(line[star + 1 + i]);
        if (h < 0) {
            *code = PROTO_E_CRC;
            return PROTO_PARSE_NAK;
        }
        crc = (uint16_t)((crc << 4) | (uint16_t)h);
    }
    if (proto_crc16(line, star) != crc) {
        *code = PROTO_E_CRC;
        return PROTO_PARSE_NAK;
    }
    len = star;
    /* Seq: '@' and the text up to the first space (or the end). */
    if (len < 1 || line[0] != '@') {
        *code = PROTO_E_SYNTAX;
        return PROTO_PARSE_NAK;
    }
    pos = find(line, 1, len, ' ');
    if (!parse_num(line + 1, (uint8_t)(pos - 1), 0, &seq)) {
        *code = PROTO_E_SYNTAX;
        return PROTO_PARSE_NAK;
    }
    if (seq > 255) {
        *code = PROTO_E_RANGE;
        return PROTO_PARSE_NAK;
    }
    req->seq = (uint8_t)seq;
    /* From here the seq is trusted. The verb is the text up to the next
     * space; an empty one (no verb, or two spaces) is malformed. */
    if (pos >= len) {
        *code = PROTO_E_SYNTAX;
        return PROTO_PARSE_ERR;
    }
    start = (uint8_t)(pos + 1);
    pos = find(line, start, len, ' ');
    vlen = (uint8_t)(pos - start);
    if (vlen == 0) {
        *code = PROTO_E_SYNTAX;
        return PROTO_PARSE_ERR;
    }
    for (v = PROTO_HELLO; v < PROTO_VERB_COUNT; v++) {
        const char *name = verb_names[v];
        if (strlen(name) == vlen && memcmp(name, line + start, vlen) == 0) {
            break;
        }
    }
    if (v == PROTO_VERB_COUNT) {
        *code = PROTO_E_UNKNOWN;
        return PROTO_PARSE_ERR;
    }
    req->verb = v;
    /* Arguments, each after exactly one space. */
    while (pos < len) {
        start = (uint8_t)(pos + 1);
        pos = find(line, start, len, ' ');
        if (req->nargs >= verb_nargs[v] ||
            !parse_num(line + start, (uint8_t)(pos - start), 1, &req->args[req->nargs])) {
            *code = PROTO_E_SYNTAX;
            return PROTO_PARSE_ERR;
        }
        req->nargs++;
    }
    if (req->nargs != verb_nargs[v]) {
        *code = PROTO_E_SYNTAX;
        return PROTO_PARSE_ERR;
    }
    *code = 0;
    return PROTO_PARSE_OK;
}

/* --- execution --- */

void proto_init(proto_t *p, motor_t *m, proto_emit_fn emit, proto_led_fn led, void *ctx)
{
    p->len = 0;
    p->overlong = 0;
    p->have_last = 0;
    p->last_seq = 0;
    p->last_resp_len = 0;
    p->motor = m;
    p->emit = emit;
    p->led = led;
    p->ctx = ctx;
    p->session = 0;
    p->latch_saved = latch_port_read();
    motor_restore_latch(m, latch_decode(p->latch_saved));
}

void proto_boot(proto_t *p)
{
    builder_t b;
    b.len = 0;
    put_str(&b, "! BOOT PICKCELL");
    put_sp_int(&b, CONFIG_PROTOCOL_VERSION);
    put_str(&b, " " CONFIG_FW_VERSION);
    p->emit(p->ctx, "\n", 1);
    send(p, &b);
}

static void respond_err(proto_t *p, uint8_t seq, uint8_t code)
{
    builder_t b;
    begin_response(&b, seq);
    put_str(&b, " ERR");
    put_sp_int(&b, code);
    put_str(&b, " ");
    put_str(&b, error_names[code]);
    respond(p, seq, &b, 1);
}

static void execute(proto_t *p, const proto_request_t *req)
{
    builder_t b;
    uint8_t i;
    uint8_t remember = 1;
    begin_response(&b, req->seq);
    switch (req->verb) {
    case PROTO_HELLO:
        put_str(&b, " OK PICKCELL");
        put_sp_int(&b, CONFIG_PROTOCOL_VERSION);
        put_str(&b, " " CONFIG_FW_VERSION);
        put_sp_int(&b, CONFIG_MOTORS);
        put_sp_int(&b, CONFIG_MAX_MOVE_MS);
        put_sp_int(&b, CONFIG_WATCHDOG_MS);
        /* HELLO starts a session: forget the remembered seq. */
        p->have_last = 0;
        p->session = 1;
        remember = 0;
        break;
    case PROTO_PING:
        put_str(&b, " OK");
        break;
    case PROTO_MOVE: {
        int16_t ms[CONFIG_MOTORS];
        motor_start_t r;
        for (i = 0; i < CONFIG_MOTORS; i++) {
            ms[i] = (int16_t)req->args[i]; /* in range: proto_line checked */
        }
        r = motor_start(p->motor, ms, req->seq);
        if (r == MOTOR_START_BUSY) {
            respond_err(p, req->seq, PROTO_E_BUSY);
            return;
        }
        if (r == MOTOR_START_ESTOP) {
            respond_err(p, req->seq, PROTO_E_ESTOP);
            return;
        }
        if (r == MOTOR_START_FAULT) {
            respond_err(p, req->seq, PROTO_E_FAULT);
            return;
        }
        put_str(&b, " OK");
        break;
    }
    case PROTO_STOP:
        motor_stop(p->motor);
        put_str(&b, " OK");
        break;
    case PROTO_STATUS: {
        int16_t rem[CONFIG_MOTORS];
        motor_state_t st = motor_status(p->motor, rem);
        put_str(&b, " OK ");
        put_str(&b, state_names[st]);
        for (i = 0; i < CONFIG_MOTORS; i++) {
            put_sp_int(&b, rem[i]);
        }
        break;
    }
    case PROTO_LED:
        if (p->led) {
            p->led(p->ctx, (uint8_t)req->args[0]);
        }
        put_str(&b, " OK");
        break;
    case PROTO_RESET:
        motor_reset(p->motor);
        put_str(&b, " OK");
        break;
    default:
        respond_err(p, req->seq, PROTO_E_UNKNOWN);
        return;
    }
    respond(p, req->seq, &b, remember);
}

/* The argument ranges of a parsed request: 0, or PROTO_E_RANGE. */
static uint8_t check_ranges(const proto_request_t *req)
{
    uint8_t i;
    if (req->verb == PROTO_MOVE) {
        for (i = 0; i < CONFIG_MOTORS; i++) {
            int32_t a = req->args[i];
            if (a > CONFIG_MAX_MOVE_MS || a < -(int32_t)CONFIG_MAX_MOVE_MS) {
                return PROTO_E_RANGE;
            }
        }
    } else if (req->verb == PROTO_LED && req->args[0] != 0 && req->args[0] != 1) {
        return PROTO_E_RANGE;
    }
    return 0;
}

void proto_line(proto_t *p, const char *line, uint8_t len, uint16_t eol_tick)
{
    proto_request_t req;
    uint8_t code = 0;
    proto_parse_t r;
    /* Events that are due go out before this line's response. */
    proto_poll(p);
    r = proto_parse(line, len, &req, &code);
    if (r == PROTO_PARSE_NAK) {
        send_nak(p, code);
        return;
    }
    if (r == PROTO_PARSE_OK) {
        code = check_ranges(&req);
        if (code) {
            r = PROTO_PARSE_ERR;
        }
    }
    if (r == PROTO_PARSE_OK) {
        /* A request that decodes and passes: host activity for the
         * watchdog, even if the device's state refuses it. A line the
         * decoder refused (SYNTAX, UNKNOWN, RANGE) is not. */
        motor_kick(p->motor, eol_tick);
    }
    if (p->have_last && req.seq == p->last_seq &&
        !(r == PROTO_PARSE_OK && req.verb == PROTO_HELLO)) {
        /* Retransmission: the remembered response again, nothing executed. */
        p->emit(p->ctx, p->last_resp, p->last_resp_len);
        return;
    }
    if (r == PROTO_PARSE_ERR) {
        respond_err(p, req.seq, code);
        return;
    }
    if (!p->session && req.verb != PROTO_HELLO) {
        /* Reset since the last HELLO: the host's request may be a
         * retransmission of one the device ran before the reset. */
        respond_err(p, req.seq, PROTO_E_NOSESSION);
        return;
    }
    execute(p, &req);
}

void proto_feed(proto_t *p, uint8_t byte, uint16_t eol_tick)
{
    if (byte == PROTO_ESTOP_BYTE) {
        /* The interrupt took the e-stop; drop any partial line. */
        p->len = 0;
        p->overlong = 0;
        return;
    }
    if (byte == '\r') {
        return;
    }
    if (byte == '\n') {
        if (p->overlong) {
            /* Answered once, at the end of the discarded line. */
            p->overlong = 0;
            proto_poll(p);
            send_nak(p, PROTO_E_TOOLONG);
        } else if (p->len > 0) {
            proto_line(p, p->line, p->len, eol_tick);
        }
        p->len = 0;
        return;
    }
    if (p->overlong) {
        return;
    }
    if (p->len >= CONFIG_LINE_MAX - 1) {
        /* The 96th byte is not '\n': too long; discard up to the next '\n'. */
        p->overlong = 1;
        p->len = 0;
        return;
    }
    p->line[p->len++] = (char)byte;
}

static void send_events(proto_t *p, const motor_events_t *ev);

void proto_poll(proto_t *p)
{
    motor_events_t ev;
    int16_t rem[CONFIG_MOTORS];
    uint8_t want;
    if (motor_take_events(p->motor, &ev)) {
        send_events(p, &ev);
    }
    /* The latch kept across resets: written here, in the main loop, never
     * in the interrupt that latched it, and only when it changed. */
    want = latch_encode(motor_status(p->motor, rem));
    if (want != p->latch_saved) {
        latch_port_write(want);
        p->latch_saved = want;
    }
}

static void send_events(proto_t *p, const motor_events_t *ev)
{
    builder_t b;
    uint8_t i;
    if (ev->flags & MOTOR_EV_ESTOP) {
        b.len = 0;
        put_str(&b, "! ESTOP");
        send(p, &b);
    }
    if (ev->flags & MOTOR_EV_WATCHDOG) {
        b.len = 0;
        put_str(&b, "! FAULT WATCHDOG");
        send(p, &b);
    }
    if (ev->flags & MOTOR_EV_DONE) {
        b.len = 0;
        put_str(&b, "! DONE");
        put_sp_int(&b, ev->done_seq);
        for (i = 0; i < CONFIG_MOTORS; i++) {
            put_sp_int(&b, ev->done_ran[i]);
        }
        put_str(&b, " ");
        put_str(&b, why_names[ev->done_why]);
        send(p, &b);
    }
}
