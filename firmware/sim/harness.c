/* pickcell-sim: runs the pickcell firmware ELF in simavr (an emulated
 * ATmega328P at 16 MHz), with UART0 on a pseudo-terminal (uart_pty from
 * libsimavrparts), emulated time held in step with wall time, and every
 * motor pin change logged with its emulated time. The Rust integration
 * tests and `pickcell sim-device --firmware` drive the firmware through
 * the pty with the host's own ArmLink and read the pin log.
 *
 * Usage: pickcell-sim [--link PATH] [--log FILE] [--free-run] FIRMWARE.elf
 *
 * Like an Arduino Uno, whose USB serial chip resets the ATmega when the host
 * opens the port (DTR auto-reset), the harness holds the MCU in reset until
 * a host opens the pty and resets it each time the pty is opened again, so
 * the host always sees BOOT. --free-run starts the MCU at once and never
 * resets it (its BOOT then goes to nobody).
 *
 * The emulated EEPROM is kept across every reset (simavr resets no EEPROM,
 * like the chip), so the latched ESTOP / FAULT the firmware stores there
 * survives the auto-reset and the AVR watchdog; it lasts as long as this
 * process (a new harness is a new chip, EEPROM erased).
 * tests/firmware_sim.rs checks it across an AVR-watchdog reset.
 *
 * stdout, line buffered: first "PTY <path>" once UART0 is on the pty,
 * then (unless --log FILE is given, which receives them instead) the log:
 *   PIN <cycle> <ns> <name> <level>   a motor or LED pin changed; name is
 *                                     base+ base- shoulder+ ... gripper- led,
 *                                     level 0 or 1
 *   RX <cycle> <ns> <hex>             UART0 received 0x0a ('\n') or 0x18 (e-stop):
 *                                     the byte's stop bit is in and the receive
 *                                     interrupt is raised
 *   RESET <cycle> <ns>                the MCU was reset (power-up, the host opened
 *                                     the pty, or the AVR watchdog); PIN ... 0 lines
 *                                     follow for the pins that were high
 *   LAG <cycle> <ns> <lag_us>         emulation fell behind wall time by more
 *                                     than 5 ms (logged at most once a second)
 *   END <cycle> <ns> <wall_ns>        the harness stops; wall_ns is the wall time
 *                                     over the same span as ns
 * cycle counts CPU cycles from power-up; ns = cycle * 1e9 / 16e6, the
 * emulated time in nanoseconds. SIGTERM / SIGINT end it cleanly. */
#define _GNU_SOURCE
#include <errno.h>
#include <inttypes.h>
#include <poll.h>
#include <sys/inotify.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>
#include <avr_ioport.h>
#include <avr_uart.h>
#include <parts/uart_pty.h>

#include "config.h"
#include "pins_atmega328p.h"

#define NPINS (2 * CONFIG_MOTORS + 1)

/* Vector number of USART_RX on the ATmega328P (avr-libc iom328p.h). */
#define USART_RX_VECT_NUM 18

/* Opens of the pty within this long after an auto-reset cause no other, ns. */
#define RESET_SETTLE_NS 10000000ULL

static const char *const motor_names[CONFIG_MOTORS] = {"base", "shoulder", "elbow", "wrist", "gripper"};

typedef struct {
    char name[16];
    int level;
} pin_t;

static avr_t *avr;
static FILE *log_out;
static pin_t pins[NPINS];
static volatile sig_atomic_t stop_requested;
static uart_pty_t pty;

static uint64_t cycle_ns(avr_cycle_count_t c)
{
    return (uint64_t)c * 1000000000ULL / (uint64_t)avr->frequency;
}

static void pin_changed(struct avr_irq_t *irq, uint32_t value, void *param)
{
    pin_t *p = (pin_t *)param;
    int level = value ? 1 : 0;
    (void)irq;
    if (level == p->level) {
        return;
    }
    p->level = level;
    fprintf(log_out, "PIN %" PRIu64 " %" PRIu64 " %s %d\n", (uint64_t)avr->cycle, cycle_ns(avr->cycle),
            p->name, level);
}

/* Bytes handed to UART0 by uart_pty and not yet received by the MCU: the
 * UART model delivers them one per byte time, each raising the receive
 * interrupt, which is when a byte has really arrived (its stop bit). */
#define RXQ 4096
static uint8_t rx_queue[RXQ];
static unsigned rx_head, rx_tail;

static void uart_in(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (((rx_head + 1) % RXQ) != rx_tail) {
        rx_queue[rx_head] = (uint8_t)value;
        rx_head = (rx_head + 1) % RXQ;
    }
}

/* USART_RX interrupt pending changed: on a raise, the next byte arrived. */
static void rx_pending(struct avr_irq_t *irq, uint32_t value, void *param)
{
    uint8_t byte;
    (void)irq;
    (void)param;
    if (!value || rx_tail == rx_head) {
        return;
    }
    byte = rx_queue[rx_tail];
    rx_tail = (rx_tail + 1) % RXQ;
    if (byte == 0x0a || byte == 0x18) {
        fprintf(log_out, "RX %" PRIu64 " %" PRIu64 " %02x\n", (uint64_t)avr->cycle, cycle_ns(avr->cycle),
                (unsigned)byte);
    }
}

/* Every reset of the MCU (power-up reset by the harness, the host opening
 * the pty, the AVR watchdog): its pins become inputs, which the H-bridge
 * inputs' pull-downs hold low (firmware/README.md), so every motor stops. */
static void (*core_reset)(avr_t *a);

static void on_reset(avr_t *a)
{
    int k;
    if (core_reset) {
        core_reset(a);
    }
    fprintf(log_out, "RESET %" PRIu64 " %" PRIu64 "\n", (uint64_t)a->cycle, cycle_ns(a->cycle));
    for (k = 0; k < NPINS; k++) {
        if (pins[k].level) {
            pins[k].level = 0;
            fprintf(log_out, "PIN %" PRIu64 " %" PRIu64 " %s 0\n", (uint64_t)a->cycle, cycle_ns(a->cycle),
                    pins[k].name);
        }
    }
    rx_head = rx_tail = 0;
}

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* The CPU sleeps until the next timer: skip ahead; the main loop below
 * keeps emulated time in step with wall time. */
static void sleep_skip(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    (void)how_long;
}

static uint64_t wall_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ULL + (uint64_t)ts.tv_nsec;
}

static void watch_pin(char port, int bit, pin_t *p)
{
    avr_irq_t *irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit);
    p->level = 0;
    if (irq) {
        avr_irq_register_notify(irq, pin_changed, p);
    } else {
        fprintf(stderr, "pickcell-sim: no IRQ for port %c bit %d\n", port, bit);
        exit(2);
    }
}

/* Hosts that have the pty open, counted from inotify open / close events
 * on the slave device (uart_pty itself holds the slave open from before
 * the watch, so it is not counted). Returns 1 when a host opened the pty
 * since the last call while no other host had it open. */
static int host_opened(int ino, int *open_count)
{
    char buf[4096] __attribute__((aligned(__alignof__(struct inotify_event))));
    int opened = 0;
    for (;;) {
        ssize_t n = read(ino, buf, sizeof buf);
        char *ptr;
        if (n <= 0) {
            break;
        }
        for (ptr = buf; ptr < buf + n;) {
            const struct inotify_event *ev = (const struct inotify_event *)ptr;
            if (ev->mask & IN_OPEN) {
                if (*open_count == 0) {
                    opened = 1;
                }
                (*open_count)++;
            }
            if (ev->mask & (IN_CLOSE_WRITE | IN_CLOSE_NOWRITE)) {
                if (*open_count > 0) {
                    (*open_count)--;
                }
            }
            ptr += sizeof(struct inotify_event) + ev->len;
        }
    }
    return opened;
}

static void usage(void)
{
    fprintf(stderr, "usage: pickcell-sim [--link PATH] [--log FILE] [--free-run] FIRMWARE.elf\n");
    exit(2);
}

int main(int argc, char **argv)
{
    const char *link_path = NULL;
    const char *log_path = NULL;
    const char *elf_path = NULL;
    elf_firmware_t fw;
    static const uint8_t plus[CONFIG_MOTORS] = PINS_MOTOR_PLUS_BITS;
    static const uint8_t minus[CONFIG_MOTORS] = PINS_MOTOR_MINUS_BITS;
    const char *ports = PINS_MOTOR_PORTS;
    uint64_t start;
    uint64_t last_lag_report = 0;
    int i;
    int free_run = 0;
    int ino;
    int open_count = 0;
    uint64_t last_reset = 0;

    for (i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--free-run") == 0) {
            free_run = 1;
            continue;
        }
        if (strcmp(argv[i], "--link") == 0 && i + 1 < argc) {
            link_path = argv[++i];
        } else if (strcmp(argv[i], "--log") == 0 && i + 1 < argc) {
            log_path = argv[++i];
        } else if (argv[i][0] == '-') {
            usage();
        } else if (!elf_path) {
            elf_path = argv[i];
        } else {
            usage();
        }
    }
    if (!elf_path) {
        usage();
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    log_out = stdout;
    if (log_path) {
        log_out = fopen(log_path, "w");
        if (!log_out) {
            fprintf(stderr, "pickcell-sim: cannot write log %s: %s\n", log_path, strerror(errno));
            return 1;
        }
        setvbuf(log_out, NULL, _IOLBF, 0);
    }

    memset(&fw, 0, sizeof fw);
    if (access(elf_path, R_OK) != 0 || elf_read_firmware(elf_path, &fw) != 0) {
        fprintf(stderr, "pickcell-sim: cannot read firmware %s\n", elf_path);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "pickcell-sim: simavr has no atmega328p core\n");
        return 1;
    }
    avr_init(avr);
    fw.frequency = (uint32_t)F_CPU;
    strncpy(fw.mmcu, "atmega328p", sizeof fw.mmcu - 1);
    avr_load_firmware(avr, &fw);
    avr->frequency = (uint32_t)F_CPU;
    avr->sleep = sleep_skip;
    core_reset = avr->reset;
    avr->reset = on_reset;
    avr->log = 1; /* errors only */

    for (i = 0; i < CONFIG_MOTORS; i++) {
        snprintf(pins[2 * i].name, sizeof pins[2 * i].name, "%s+", motor_names[i]);
        snprintf(pins[2 * i + 1].name, sizeof pins[2 * i + 1].name, "%s-", motor_names[i]);
        watch_pin(ports[i], plus[i], &pins[2 * i]);
        watch_pin(ports[i], minus[i], &pins[2 * i + 1]);
    }
    snprintf(pins[NPINS - 1].name, sizeof pins[NPINS - 1].name, "led");
    watch_pin(PINS_LED_PORT, PINS_LED_BIT, &pins[NPINS - 1]);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), uart_in, NULL);
    avr_irq_register_notify(avr_get_interrupt_irq(avr, USART_RX_VECT_NUM), rx_pending, NULL);

    uart_pty_init(avr, &pty);
    uart_pty_connect(&pty, '0');
    ino = inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
    if (ino < 0 || inotify_add_watch(ino, pty.pty.slavename, IN_OPEN | IN_CLOSE) < 0) {
        if (!free_run) {
            fprintf(stderr, "pickcell-sim: cannot watch %s for opens (%s); use --free-run\n",
                    pty.pty.slavename, strerror(errno));
            return 1;
        }
    }
    /* Only now, with the watch in place, may a host find the pty. */
    if (link_path) {
        unlink(link_path);
        if (symlink(pty.pty.slavename, link_path) != 0) {
            fprintf(stderr, "pickcell-sim: cannot link %s -> %s: %s\n", link_path, pty.pty.slavename,
                    strerror(errno));
            return 1;
        }
    }
    printf("PTY %s\n", pty.pty.slavename);

    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);

    if (!free_run) {
        /* Held in reset until a host opens the port. */
        while (!stop_requested && !host_opened(ino, &open_count)) {
            struct timespec ts = {0, 1000000L};
            nanosleep(&ts, NULL);
        }
        avr_reset(avr);
        last_reset = wall_ns();
    }
    start = wall_ns() - cycle_ns(avr->cycle);
    while (!stop_requested) {
        int state = cpu_Running;
        uint64_t emu, wall;
        if (!free_run && host_opened(ino, &open_count) && wall_ns() - last_reset >= RESET_SETTLE_NS) {
            /* The port was opened again: DTR auto-reset, at once, so the
             * host's first bytes meet the new firmware. Opens within
             * RESET_SETTLE_NS of a reset are one (a host that opens,
             * closes and reopens while it sets the port up). */
            avr_reset(avr);
            last_reset = wall_ns();
        }
        for (i = 0; i < 2000; i++) {
            state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed) {
                break;
            }
        }
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "pickcell-sim: firmware stopped (%s)\n", state == cpu_Done ? "done" : "crashed");
            break;
        }
        emu = cycle_ns(avr->cycle);
        wall = wall_ns() - start;
        if (emu > wall + 200000ULL) {
            uint64_t d = emu - wall;
            struct timespec ts = {(time_t)(d / 1000000000ULL), (long)(d % 1000000000ULL)};
            nanosleep(&ts, NULL);
        } else if (wall > emu + 5000000ULL && wall - last_lag_report > 1000000000ULL) {
            last_lag_report = wall;
            fprintf(log_out, "LAG %" PRIu64 " %" PRIu64 " %" PRIu64 "\n", (uint64_t)avr->cycle, emu,
                    (uint64_t)((wall - emu) / 1000ULL));
        }
    }
    /* Not uart_pty_stop(): its thread does not leave select() on this
     * simavr version, so the join would hang; the process exit closes
     * the pty. */
    if (link_path) {
        unlink(link_path);
    }
    fprintf(log_out, "END %" PRIu64 " %" PRIu64 " %" PRIu64 "\n", (uint64_t)avr->cycle, cycle_ns(avr->cycle),
            wall_ns() - start);
    fflush(log_out);
    fflush(stdout);
    _exit(0);
}
