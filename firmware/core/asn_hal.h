/* The hardware abstraction: what a board implements for the portable core (docs/firmware.md,
 * "Porting to a new board"). Every function is called from the one loop, never from an
 * interrupt; a board may fill its buffers from interrupts. */
#ifndef ASN_HAL_H
#define ASN_HAL_H

#include <stddef.h>
#include <stdint.h>

/* Microseconds since reset, monotonic, 64-bit (extend a 32-bit timer: docs/protocol.md). */
uint64_t asn_hal_micros(void);

/* Wait until asn_hal_micros() >= t_us, or return earlier when a byte from the host arrives
 * (a board without a way to wake on input may simply return at once: the loop then polls). */
void asn_hal_idle_until(uint64_t t_us);

/* Serial port. read: up to cap bytes already received, without blocking; returns the count
 * (0: none). write: queue n bytes for sending (may block until there is room). */
size_t asn_hal_serial_read(uint8_t *buf, size_t cap);
void asn_hal_serial_write(const uint8_t *p, size_t n);

/* Motor command of one DOF, once per tick: torque in N·m (a torque drive) or joint speed in
 * rad/s (a velocity drive such as a stepper), per the board's command kind. 0 is safe. */
void asn_hal_motor(uint8_t dof, float command);

/* Encoder (or step) count of one DOF, as a signed count of 2*pi/counts_per_rev rad from the
 * board's zero (the angle is position_offset_rad + count * 2*pi / counts_per_rev), or
 * ASN_ENCODER_NO_READING when the board has no valid reading (a cable off, an error bit of
 * the encoder's interface): the device then reports NaN and faults (SENSOR). */
#define ASN_ENCODER_NO_READING INT32_MIN
int32_t asn_hal_encoder(uint8_t dof);

/* One conversion of an ADC channel (FSR, sEMG), raw counts (a 10-bit ADC: 0-1023). */
uint16_t asn_hal_adc(uint8_t channel);

/* The firmware's own log of one tick (time, output, state, cause), for tests and bench work:
 * a board without a log port does nothing. */
void asn_hal_log_tick(uint64_t t_us, uint8_t dof, float output, uint8_t state, uint8_t cause);

#endif
