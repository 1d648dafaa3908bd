/* port_host.c: the motor_port_* functions for the host unit tests. The
 * "pins" are an array; every change is recorded with the test's tick
 * count so a test can measure how long each motor was driven. */
#include "port_host.h"

#include "latch.h"

int8_t host_pins[CONFIG_MOTORS];
uint32_t host_tick;
host_change_t host_changes[HOST_MAX_CHANGES];
unsigned host_nchanges;
unsigned host_locked;

uint8_t motor_port_lock(void)
{
    host_locked++;
    return 0;
}

void motor_port_unlock(uint8_t saved)
{
    (void)saved;
    host_locked--;
}

void motor_port_apply(const volatile int8_t drive[CONFIG_MOTORS])
{
    unsigned i;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        if (drive[i] != host_pins[i] && host_nchanges < HOST_MAX_CHANGES) {
            host_changes[host_nchanges].tick = host_tick;
            host_changes[host_nchanges].motor = (uint8_t)i;
            host_changes[host_nchanges].from = host_pins[i];
            host_changes[host_nchanges].to = drive[i];
            host_nchanges++;
        }
        host_pins[i] = drive[i];
    }
}

void host_reset_pins(void)
{
    unsigned i;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        host_pins[i] = 0;
    }
    host_nchanges = 0;
    host_tick = 0;
}

uint8_t host_eeprom = 0xFF;
unsigned host_eeprom_writes;

uint8_t latch_port_read(void)
{
    return host_eeprom;
}

void latch_port_write(uint8_t byte)
{
    host_eeprom = byte;
    host_eeprom_writes++;
}

void host_eeprom_erase(void)
{
    host_eeprom = 0xFF;
    host_eeprom_writes = 0;
}
