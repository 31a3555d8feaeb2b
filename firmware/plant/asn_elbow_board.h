/* The elbow joint the plant simulates (asn_plant_elbow), described as a board: the values the
 * posix board and the Cortex-M board under QEMU share. */
#ifndef ASN_ELBOW_BOARD_H
#define ASN_ELBOW_BOARD_H

#include "asn_device.h"

/* Fill b with the elbow: one torque-driven DOF named "elbow" with the emulator's actuator
 * limit, range and encoder, the device's speed and jump limits for this plant, the host
 * supervisor's fade, i2t off, the emulator's host timeout and bad-frame limit; name, firmware,
 * the default rate and the board's maximum rate are the caller's. */
void asn_elbow_board(asn_board *b, const char *name, const char *firmware, uint16_t rate_hz,
                     uint16_t max_rate_hz);

#endif
