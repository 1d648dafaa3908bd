/* test_proto.c: host unit tests of the device side of the protocol
 * (proto.c on motor.c), driven by tests/vectors/protocol.txt:
 *  - every `req` vector is fed byte by byte to a fresh IDLE device, as the
 *    UART interrupt and main loop do, and the lines the device sends must
 *    be exactly the answers its expectation implies (SIM verbs answered
 *    ERR 3 UNKNOWN, as the vector file's header says for the firmware);
 *  - every single-line OK / ERR / EVT `dev` vector must encode to exactly
 *    its LINE (CRC and framing);
 *  - the responses and events the firmware itself produces (BOOT, HELLO,
 *    STATUS, BUSY / ESTOP / FAULT refusals, DONE with OK / STOPPED /
 *    WATCHDOG / ESTOP, FAULT WATCHDOG) are provoked and must equal the
 *    vector file's lines byte for byte;
 *  - retransmission: answered from memory and executed once. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "latch.h"
#include "port_host.h"
#include "proto.h"
#include "vectors.h"

int test_failures;

#define MAX_OUT 16
static char out[MAX_OUT][CONFIG_LINE_MAX + 2];
static int nout;
static int led_state;
static motor_t m;
static proto_t p;
static vector_t *vec;
static int nvec;

static void emit(void *ctx, const char *line, uint8_t len)
{
    (void)ctx;
    if (nout < MAX_OUT) {
        memcpy(out[nout], line, len);
        out[nout][len] = 0;
        nout++;
    }
}

static void led(void *ctx, uint8_t on)
{
    (void)ctx;
    led_state = on;
}

/* A chip reset (power-up, brown-out, watchdog): RAM starts over, the
 * latch byte's EEPROM keeps what it had. No BOOT sent, no session. */
static void power_up(void)
{
    host_reset_pins();
    motor_init(&m);
    proto_init(&p, &m, emit, led, NULL);
    nout = 0;
    led_state = -1;
}

static void send_request(const char *payload);

/* A new device (erased EEPROM) after power-up and HELLO: IDLE, in a
 * session, nothing remembered, nothing sent yet. */
static void fresh(void)
{
    host_eeprom_erase();
    power_up();
    send_request("@200 HELLO");
    nout = 0;
}

/* What the UART interrupt and the main loop do with one received byte. */
static void receive(uint8_t byte)
{
    if (byte == PROTO_ESTOP_BYTE) {
        motor_estop(&m);
    }
    proto_feed(&p, byte, motor_now(&m));
    proto_poll(&p);
}

static void receive_str(const char *s)
{
    while (*s) {
        receive((uint8_t)*s++);
    }
}

static void tick(unsigned n)
{
    while (n--) {
        host_tick++;
        motor_tick(&m);
        proto_poll(&p);
    }
}

/* A request line with its CRC and '\n'. */
static void send_request(const char *payload)
{
    char buf[CONFIG_LINE_MAX + 8];
    uint8_t n = proto_frame(buf, payload, (uint8_t)strlen(payload));
    buf[n] = 0;
    receive_str(buf);
}

/* The device line of a `dev` vector whose EXPECT is exactly `expect`. */
static const char *dev_line(const char *expect)
{
    int i;
    for (i = 0; i < nvec; i++) {
        if (strcmp(vec[i].kind, "dev") == 0 && strcmp(vec[i].expect, expect) == 0) {
            return vec[i].line_text;
        }
    }
    fprintf(stderr, "test_proto: no dev vector with EXPECT \"%s\"\n", expect);
    test_failures++;
    return "";
}

/* out[k] must be the dev vector line for expect, plus '\n'. */
static void check_out(int k, const char *expect)
{
    const char *want = dev_line(expect);
    char with_nl[CONFIG_LINE_MAX + 2];
    snprintf(with_nl, sizeof with_nl, "%s\n", want);
    if (k >= nout) {
        fprintf(stderr, "test_proto: expected line %d \"%s\", device sent only %d\n", k, want, nout);
        test_failures++;
    } else if (strcmp(out[k], with_nl) != 0) {
        fprintf(stderr, "test_proto: line %d is \"%.*s\", expected \"%s\"\n", k,
                (int)strlen(out[k]) - 1, out[k], want);
        test_failures++;
    }
}

/* The CRC and framing of every line the device sent. */
static void check_frames(void)
{
    int k;
    for (k = 0; k < nout; k++) {
        char *star = strchr(out[k], '*');
        size_t len = strlen(out[k]);
        unsigned crc = 0;
        CHECK(len <= CONFIG_LINE_MAX);
        CHECK(star != NULL && (size_t)(star - out[k]) + 6 == len && out[k][len - 1] == '\n');
        if (star && sscanf(star + 1, "%4X", &crc) == 1) {
            CHECK_EQ(crc, proto_crc16(out[k], (uint16_t)(star - out[k])));
        }
    }
}

/* --- req vectors --- */

/* Is the request with this seq in the vector's stream a SIM verb? */
static int is_sim(const vector_t *v, const char *seq)
{
    char pat[16];
    char text[VEC_MAX_BYTES];
    size_t i, k = 0;
    for (i = 0; i < v->nbytes && k + 1 < sizeof text; i++) {
        if (v->bytes[i] != '\r') {
            text[k++] = (char)v->bytes[i];
        }
    }
    text[k] = 0;
    snprintf(pat, sizeof pat, "@%s SIM", seq);
    return strstr(text, pat) != NULL;
}

typedef struct {
    motor_state_t state;
    int have_last;
    char last_seq[8];
    char last_answer[CONFIG_LINE_MAX];
} model_t;

/* The answer (without CRC) the firmware must send for one expected item. */
static int expected_answer(const vector_t *v, const char *item, model_t *md, char *ans, size_t n,
                           int *move_args, int *led_arg)
{
    char w[8][32];
    int nw = sscanf(item, "%31s %31s %31s %31s %31s %31s %31s %31s", w[0], w[1], w[2], w[3], w[4],
                    w[5], w[6], w[7]);
    if (nw >= 1 && strcmp(w[0], "ESTOP") == 0) {
        md->state = MOTOR_ESTOP;
        snprintf(ans, n, "! ESTOP");
        return 1;
    }
    if (nw == 3 && strcmp(w[0], "NAK") == 0) {
        snprintf(ans, n, "! NAK %s %s", w[1], w[2]);
        return 1;
    }
    if (nw >= 3 && (strcmp(w[0], "REQ") == 0 || strcmp(w[0], "ERR") == 0)) {
        const char *seq = w[1];
        if (md->have_last && strcmp(md->last_seq, seq) == 0 &&
            !(strcmp(w[0], "REQ") == 0 && strcmp(w[2], "HELLO") == 0)) {
            snprintf(ans, n, "%s", md->last_answer);
            return 1;
        }
        if (is_sim(v, seq)) {
            snprintf(ans, n, "@%s ERR 3 UNKNOWN", seq);
        } else if (strcmp(w[0], "ERR") == 0) {
            snprintf(ans, n, "@%s ERR %s %s", seq, w[2], nw > 3 ? w[3] : "");
        } else if (strcmp(w[2], "HELLO") == 0) {
            snprintf(ans, n, "@%s OK PICKCELL 1 " CONFIG_FW_VERSION " 5 %d %d", seq, CONFIG_MAX_MOVE_MS,
                     CONFIG_WATCHDOG_MS);
            md->have_last = 0;
            return 1;
        } else if (strcmp(w[2], "STATUS") == 0) {
            static const char *names[] = {"IDLE", "MOVING", "ESTOP", "FAULT"};
            snprintf(ans, n, "@%s OK %s 0 0 0 0 0", seq, names[md->state]);
        } else if (strcmp(w[2], "MOVE") == 0) {
            int i;
            if (md->state == MOTOR_ESTOP) {
                snprintf(ans, n, "@%s ERR 6 ESTOP", seq);
            } else {
                snprintf(ans, n, "@%s OK", seq);
                md->state = MOTOR_MOVING;
                for (i = 0; i < 5; i++) {
                    move_args[i] = atoi(w[3 + i]);
                }
            }
        } else if (strcmp(w[2], "LED") == 0) {
            *led_arg = atoi(w[3]);
            snprintf(ans, n, "@%s OK", seq);
        } else if (strcmp(w[2], "RESET") == 0) {
            if (md->state == MOTOR_ESTOP || md->state == MOTOR_FAULT) {
                md->state = MOTOR_IDLE;
            }
            snprintf(ans, n, "@%s OK", seq);
        } else {
            /* PING, STOP */
            snprintf(ans, n, "@%s OK", seq);
        }
        md->have_last = 1;
        snprintf(md->last_seq, sizeof md->last_seq, "%s", seq);
        snprintf(md->last_answer, sizeof md->last_answer, "%s", ans);
        return 1;
    }
    return 0;
}

static void run_req_vector(const vector_t *v)
{
    char buf[VEC_MAX_EXPECT];
    char *items[16];
    int nitems = vectors_items(v->expect, buf, sizeof buf, items, 16);
    model_t md;
    int move_args[5] = {0, 0, 0, 0, 0};
    int have_move = 0;
    int led_arg = -1;
    int i;
    size_t b;
    int failed_before = test_failures;

    memset(&md, 0, sizeof md);
    md.state = MOTOR_IDLE;
    fresh();
    for (b = 0; b < v->nbytes; b++) {
        receive(v->bytes[b]);
    }
    check_frames();
    if (nout != nitems) {
        fprintf(stderr, "protocol.txt:%d: device sent %d lines, vector expects %d items\n", v->lineno,
                nout, nitems);
        test_failures++;
    }
    for (i = 0; i < nitems && i < nout; i++) {
        char ans[CONFIG_LINE_MAX];
        size_t alen;
        int args_before[5];
        memcpy(args_before, move_args, sizeof args_before);
        if (!expected_answer(v, items[i], &md, ans, sizeof ans, move_args, &led_arg)) {
            fprintf(stderr, "protocol.txt:%d: unknown item \"%s\"\n", v->lineno, items[i]);
            test_failures++;
            continue;
        }
        if (memcmp(args_before, move_args, sizeof args_before) != 0 || md.state == MOTOR_MOVING) {
            have_move = 1;
        }
        alen = strlen(ans);
        if (strncmp(out[i], ans, alen) != 0 || out[i][alen] != '*') {
            fprintf(stderr, "protocol.txt:%d: item \"%s\": device sent \"%.*s\", expected \"%s\"\n",
                    v->lineno, items[i], (int)strlen(out[i]) - 1, out[i], ans);
            test_failures++;
        }
    }
    if (have_move) {
        /* The decoded MOVE is what the motors were given. */
        int16_t rem[CONFIG_MOTORS];
        CHECK_EQ(motor_status(&m, rem), MOTOR_MOVING);
        for (i = 0; i < CONFIG_MOTORS; i++) {
            CHECK_EQ(rem[i], move_args[i]);
        }
    } else {
        int16_t rem[CONFIG_MOTORS];
        CHECK(motor_status(&m, rem) != MOTOR_MOVING);
    }
    if (led_arg >= 0) {
        CHECK_EQ(led_state, led_arg);
    } else {
        CHECK_EQ(led_state, -1);
    }
    if (test_failures != failed_before) {
        fprintf(stderr, "protocol.txt:%d: req vector failed: %s\n", v->lineno, v->line_text);
    }
}

/* --- dev vectors: encoding --- */

static void run_dev_encoding(const vector_t *v)
{
    char buf[CONFIG_LINE_MAX + 8];
    const char *star;
    size_t len = strlen(v->line_text);
    uint8_t n;
    if (strchr(v->line_text, '\\') || len > CONFIG_LINE_MAX - 1) {
        return; /* escapes or several lines: decoding vectors only */
    }
    if (strncmp(v->expect, "OK ", 3) != 0 && strncmp(v->expect, "ERR ", 4) != 0 &&
        strncmp(v->expect, "EVT ", 4) != 0) {
        return;
    }
    star = strchr(v->line_text, '*');
    if (!star) {
        return;
    }
    n = proto_frame(buf, v->line_text, (uint8_t)(star - v->line_text));
    buf[n] = 0;
    if (n != len + 1 || memcmp(buf, v->line_text, len) != 0 || buf[len] != '\n') {
        fprintf(stderr, "protocol.txt:%d: encodes to \"%.*s\", expected \"%s\"\n", v->lineno, n - 1, buf,
                v->line_text);
        test_failures++;
    }
}

/* --- what the firmware sends, against the vector lines --- */

static void test_crc_check_value(void)
{
    CHECK_EQ(proto_crc16("123456789", 9), 0x29B1);
    CHECK_EQ(proto_crc16("", 0), 0xFFFF);
}

static void test_boot_and_hello(void)
{
    host_eeprom_erase();
    power_up();
    proto_boot(&p);
    /* BOOT starts with a '\n' of its own: a line the reset cut off ends
     * there instead of swallowing the BOOT. */
    CHECK_EQ(nout, 2);
    CHECK(strcmp(out[0], "\n") == 0);
    check_out(1, "EVT BOOT PICKCELL 1 0.1.0");
    nout = 0;
    receive_str("@1 HELLO*4BD0\n");
    check_out(0, "OK 1 PICKCELL 1 0.1.0 5 10000 500");
    {
        int i;
        for (i = 0; i < CONFIG_MOTORS; i++) {
            CHECK_EQ(host_pins[i], 0);
        }
    }
}

static void keepalive_ticks(unsigned n, int *seq)
{
    unsigned t;
    char req[32];
    for (t = 0; t < n; t++) {
        if (t % 100 == 99) {
            snprintf(req, sizeof req, "@%d PING", (*seq)++);
            send_request(req);
        }
        tick(1);
    }
}

static void test_move_done_ok_and_status(void)
{
    int seq = 18;
    int k;
    fresh();
    send_request("@17 MOVE 1200 -800 0 300 0");
    CHECK_EQ(nout, 1);
    CHECK(strncmp(out[0], "@17 OK*", 7) == 0);
    nout = 0;
    send_request("@4 STATUS");
    check_out(0, "OK 4 MOVING 1200 -800 0 300 0");
    nout = 0;
    send_request("@9 MOVE 1 1 1 1 1");
    check_out(0, "ERR 9 5 BUSY");
    nout = 0;
    keepalive_ticks(1 + 1200, &seq);
    /* 12 PINGs answered, then the DONE. */
    CHECK_EQ(nout, 13);
    for (k = 0; k < nout - 1; k++) {
        CHECK(strstr(out[k], " OK*") != NULL);
    }
    check_out(nout - 1, "EVT DONE 17 1200 -800 0 300 0 OK");
    nout = 0;
    send_request("@4 STATUS");
    check_out(0, "OK 4 IDLE 0 0 0 0 0");
    check_frames();
}

static void test_stop_reports_what_ran(void)
{
    int seq = 100;
    fresh();
    send_request("@17 MOVE 1200 -800 0 300 0");
    keepalive_ticks(1 + 640, &seq);
    nout = 0;
    send_request("@3 STOP");
    CHECK_EQ(nout, 2);
    CHECK(strncmp(out[0], "@3 OK*", 6) == 0);
    check_out(1, "EVT DONE 17 640 -640 0 300 0 STOPPED");
    {
        int i;
        for (i = 0; i < CONFIG_MOTORS; i++) {
            CHECK_EQ(host_pins[i], 0);
        }
    }
}

static void test_watchdog_fault(void)
{
    fresh();
    send_request("@0 MOVE 1000 0 0 0 0");
    nout = 0;
    tick(CONFIG_WATCHDOG_MS + 1);
    CHECK_EQ(nout, 2);
    check_out(0, "EVT FAULT WATCHDOG");
    check_out(1, "EVT DONE 0 500 0 0 0 0 WATCHDOG");
    CHECK_EQ(host_pins[0], 0);
    nout = 0;
    send_request("@4 STATUS");
    check_out(0, "OK 4 FAULT 0 0 0 0 0");
    nout = 0;
    send_request("@9 MOVE 1 0 0 0 0");
    check_out(0, "ERR 9 7 FAULT");
    nout = 0;
    send_request("@10 RESET");
    send_request("@11 STATUS");
    CHECK_EQ(nout, 2);
    CHECK(strncmp(out[1], "@11 OK IDLE 0 0 0 0 0*", 22) == 0);
}

static void test_estop_inside_a_line(void)
{
    fresh();
    send_request("@255 MOVE 10 0 0 0 -10");
    tick(1 + 3);
    nout = 0;
    receive_str("@4 STA");
    receive(PROTO_ESTOP_BYTE);
    CHECK_EQ(host_pins[0], 0);
    CHECK_EQ(host_pins[4], 0);
    receive_str("TUS*4356\n"); /* the rest of the broken line: no CRC match */
    CHECK_EQ(nout, 3);
    check_out(0, "EVT ESTOP");
    check_out(1, "EVT DONE 255 3 0 0 0 -3 ESTOP");
    check_out(2, "EVT NAK 1 CRC");
    nout = 0;
    send_request("@4 STATUS");
    check_out(0, "OK 4 ESTOP 0 0 0 0 0");
    nout = 0;
    send_request("@9 MOVE 1 0 0 0 0");
    check_out(0, "ERR 9 6 ESTOP");
    nout = 0;
    send_request("@9 MOVE 20000 0 0 0 0"); /* a retransmission: same seq */
    check_out(0, "ERR 9 6 ESTOP");
    nout = 0;
    send_request("@10 MOVE 20000 0 0 0 0");
    CHECK(strncmp(out[0], "@10 ERR 4 RANGE*", 16) == 0);
    send_request("@11 RESET");
    send_request("@12 MOVE 5 0 0 0 0");
    CHECK_EQ(nout, 3);
    CHECK(strncmp(out[2], "@12 OK*", 7) == 0);
}

static void test_retransmission_executes_once(void)
{
    int16_t rem[CONFIG_MOTORS];
    int seq = 50;
    fresh();
    send_request("@5 MOVE 300 0 0 0 0");
    tick(1 + 100);
    nout = 0;
    send_request("@5 MOVE 300 0 0 0 0"); /* the OK was lost: same line again */
    CHECK_EQ(nout, 1);
    CHECK(strncmp(out[0], "@5 OK*", 6) == 0);
    CHECK_EQ(motor_status(&m, rem), MOTOR_MOVING);
    CHECK_EQ(rem[0], 200); /* not restarted */
    keepalive_ticks(250, &seq);
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    /* After the move: the remembered seq is the last PING's, a new MOVE runs. */
    nout = 0;
    send_request("@6 MOVE 0 40 0 0 0");
    send_request("@6 MOVE 0 40 0 0 0");
    CHECK_EQ(nout, 2);
    CHECK(strcmp(out[0], out[1]) == 0);
    tick(1 + 40);
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    nout = 0;
    send_request("@6 MOVE 0 40 0 0 0"); /* late duplicate after DONE: not run again */
    CHECK_EQ(nout, 1);
    CHECK(strncmp(out[0], "@6 OK*", 6) == 0);
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    /* A NAKed line does not disturb the memory. */
    receive_str("@6 MOVE 0 40 0 0 0*0000\n");
    send_request("@6 MOVE 0 40 0 0 0");
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    /* HELLO with the same seq executes, and forgets the remembered seq. */
    nout = 0;
    send_request("@6 HELLO");
    CHECK(strncmp(out[0], "@6 OK PICKCELL", 14) == 0);
    send_request("@6 MOVE 0 40 0 0 0");
    CHECK_EQ(motor_status(&m, rem), MOTOR_MOVING);
}


/* After a reset nothing but HELLO is executed: a request the host sent
 * to the device before it reset (a retransmitted MOVE) is refused with
 * ERR 9 NOSESSION instead of being run by a device that forgot its seq. */
static void test_no_session_until_hello(void)
{
    int16_t rem[CONFIG_MOTORS];
    host_eeprom_erase();
    power_up();
    send_request("@9 MOVE 100 0 0 0 0");
    check_out(0, "ERR 9 9 NOSESSION");
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    tick(10);
    CHECK_EQ(host_pins[0], 0);
    nout = 0;
    send_request("@18 PING");
    send_request("@19 STATUS");
    send_request("@20 STOP");
    send_request("@21 RESET");
    send_request("@22 LED 1");
    CHECK_EQ(nout, 5);
    CHECK(strncmp(out[0], "@18 ERR 9 NOSESSION*", 20) == 0);
    CHECK(strncmp(out[4], "@22 ERR 9 NOSESSION*", 20) == 0);
    CHECK_EQ(led_state, -1);
    /* The decoder's refusals come first; a NAK stays a NAK. */
    nout = 0;
    send_request("@23 JUMP");
    send_request("@24 MOVE 20000 0 0 0 0");
    receive_str("@25 PING*0000\n");
    CHECK_EQ(nout, 3);
    CHECK(strncmp(out[0], "@23 ERR 3 UNKNOWN*", 18) == 0);
    CHECK(strncmp(out[1], "@24 ERR 4 RANGE*", 16) == 0);
    check_out(2, "EVT NAK 1 CRC");
    /* The e-stop byte works without a session. */
    nout = 0;
    receive(PROTO_ESTOP_BYTE);
    check_out(0, "EVT ESTOP");
    CHECK_EQ(motor_status(&m, rem), MOTOR_ESTOP);
    /* HELLO starts the session; then the latch refuses MOVE as usual. */
    nout = 0;
    send_request("@26 HELLO");
    send_request("@27 MOVE 1 0 0 0 0");
    CHECK_EQ(nout, 2);
    CHECK(strncmp(out[0], "@26 OK PICKCELL", 15) == 0);
    CHECK(strncmp(out[1], "@27 ERR 6 ESTOP*", 16) == 0);
}

/* The latch survives a reset: kept in the EEPROM byte, written by the
 * main loop (proto_poll), not by the interrupt, and only when it changes;
 * only RESET clears it. */
static void test_latch_survives_reset(void)
{
    int16_t rem[CONFIG_MOTORS];
    int k;
    fresh();
    CHECK_EQ(host_eeprom_writes, 0);
    send_request("@1 MOVE 1000 0 0 0 0");
    tick(1 + 5);
    motor_estop(&m); /* what the UART interrupt does */
    CHECK_EQ(host_eeprom_writes, 0);
    proto_poll(&p); /* the main loop */
    CHECK_EQ(host_eeprom, LATCH_ESTOP);
    CHECK_EQ(host_eeprom_writes, 1);
    for (k = 0; k < 20; k++) {
        proto_poll(&p);
        tick(1);
    }
    send_request("@2 STATUS");
    CHECK_EQ(host_eeprom_writes, 1);
    /* Reset: ESTOP again, before and after HELLO. */
    power_up();
    CHECK_EQ(motor_status(&m, rem), MOTOR_ESTOP);
    send_request("@3 HELLO");
    nout = 0;
    send_request("@4 STATUS");
    send_request("@5 MOVE 10 0 0 0 0");
    check_out(0, "OK 4 ESTOP 0 0 0 0 0");
    CHECK(strncmp(out[1], "@5 ERR 6 ESTOP*", 15) == 0);
    tick(20);
    CHECK_EQ(host_pins[0], 0);
    /* RESET clears it for good. */
    send_request("@6 RESET");
    CHECK_EQ(host_eeprom, LATCH_NONE);
    power_up();
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    /* A watchdog FAULT latches across a reset too. */
    send_request("@7 HELLO");
    send_request("@8 MOVE 1000 0 0 0 0");
    tick(CONFIG_WATCHDOG_MS + 2);
    CHECK_EQ(host_eeprom, LATCH_FAULT);
    power_up();
    send_request("@9 HELLO");
    nout = 0;
    send_request("@4 STATUS");
    send_request("@11 MOVE 10 0 0 0 0");
    check_out(0, "OK 4 FAULT 0 0 0 0 0");
    CHECK(strncmp(out[1], "@11 ERR 7 FAULT*", 16) == 0);
    /* An unreadable byte is taken as FAULT. */
    host_eeprom = 0x00;
    power_up();
    CHECK_EQ(motor_status(&m, rem), MOTOR_FAULT);
}

/* docs/protocol.md: a request that decodes counts as host activity for
 * the watchdog, also one refused for the device's state (BUSY); a line
 * refused by the decoder (NAK, SYNTAX, UNKNOWN, RANGE) does not. */
static void test_refused_lines_do_not_feed_the_watchdog(void)
{
    int16_t rem[CONFIG_MOTORS];
    fresh();
    send_request("@1 MOVE 2000 0 0 0 0");
    tick(300);
    send_request("@2 MOVE 20000 0 0 0 0"); /* RANGE */
    send_request("@3 JUMP");               /* UNKNOWN */
    send_request("@4 MOVE 1 2");           /* SYNTAX */
    send_request("@5 LED 2");              /* RANGE */
    receive_str("@6 PING*0000\n");         /* NAK */
    nout = 0;
    tick(CONFIG_WATCHDOG_MS - 300 + 1);
    CHECK_EQ(motor_status(&m, rem), MOTOR_FAULT);
    check_out(0, "EVT FAULT WATCHDOG");
    /* A MOVE refused BUSY does count. */
    fresh();
    send_request("@1 MOVE 2000 0 0 0 0");
    tick(300);
    send_request("@2 MOVE 1 0 0 0 0");
    CHECK(strncmp(out[nout - 1], "@2 ERR 5 BUSY*", 14) == 0);
    tick(CONFIG_WATCHDOG_MS - 300 + 50);
    CHECK_EQ(motor_status(&m, rem), MOTOR_MOVING);
}

int main(int argc, char **argv)
{
    int i;
    int nreq = 0;
    int ndev = 0;
    const char *path = argc > 1 ? argv[1] : "../tests/vectors/protocol.txt";
    nvec = vectors_load(path, &vec);
    if (nvec <= 0) {
        fprintf(stderr, "test_proto: no vectors read from %s\n", path);
        return 1;
    }
    for (i = 0; i < nvec; i++) {
        if (strcmp(vec[i].kind, "req") == 0) {
            run_req_vector(&vec[i]);
            nreq++;
        } else if (strcmp(vec[i].kind, "dev") == 0) {
            run_dev_encoding(&vec[i]);
            ndev++;
        }
    }
    test_crc_check_value();
    test_boot_and_hello();
    test_move_done_ok_and_status();
    test_stop_reports_what_ran();
    test_watchdog_fault();
    test_estop_inside_a_line();
    test_retransmission_executes_once();
    test_no_session_until_hello();
    test_latch_survives_reset();
    test_refused_lines_do_not_feed_the_watchdog();
    free(vec);
    if (test_failures) {
        fprintf(stderr, "test_proto: %d checks failed\n", test_failures);
        return 1;
    }
    printf("test_proto: all checks passed (%d req vectors, %d dev vectors from %s)\n", nreq, ndev, path);
    return 0;
}
