/* The table of fault causes and safety states, shared with the host's safety supervisor.
 *
 * The numbers are those of asneeded.session.supervisor.FaultCause and SupervisorState; the
 * Python test tests/test_firmware.py reads this file and fails if one number or name differs.
 * ASN_WIRE_FAULT_OF() gives the DeviceFault code (docs/protocol.md, FAULT) a cause is reported
 * with on the wire: protocol version 1 has six codes, so several causes share one.
 */
#ifndef ASN_CAUSES_H
#define ASN_CAUSES_H

/* SupervisorState */
enum asn_state {
  ASN_STATE_OK = 0,           /* commands pass (clamped to the limit) */
  ASN_STATE_FADING_STOP = 1,  /* stop: the output fades to zero, then STOPPED */
  ASN_STATE_STOPPED = 2,      /* output 0 until reset */
  ASN_STATE_FAULT_FADING = 3, /* a fault: the output fades to zero, then FAULT */
  ASN_STATE_FAULT = 4         /* latched: output exactly 0 until a reset, refused while the cause persists */
};

/* FaultCause */
enum asn_cause {
  ASN_CAUSE_NONE = 0,
  ASN_CAUSE_POSITION_LIMIT = 1,    /* position outside [min, max] */
  ASN_CAUSE_VELOCITY_LIMIT = 2,    /* |velocity| beyond its limit */
  ASN_CAUSE_TORQUE_SATURATION = 3, /* a command beyond the torque limit (the device: at once) */
  ASN_CAUSE_NONFINITE_COMMAND = 4, /* a NaN or infinite command */
  ASN_CAUSE_NONFINITE_SENSOR = 5,  /* a NaN or infinite position or velocity */
  ASN_CAUSE_WATCHDOG = 6,          /* the other side went silent (the device: the host timeout) */
  ASN_CAUSE_OPERATOR_STOP = 7,
  ASN_CAUSE_DEVICE_FAULT = 8,      /* the host only: the device reports a latched fault */
  ASN_CAUSE_THERMAL = 9,           /* the motor's i2t thermal limit */
  ASN_CAUSE_ENCODER_JUMP = 10,     /* the device only: the angle moved further in one tick than the joint can */
  ASN_CAUSE_BAD_FRAMES = 11        /* the device only: too many malformed frames from the host */
};
#define ASN_N_CAUSES 12

/* DeviceFault, the code of a FAULT frame */
enum asn_wire_fault {
  ASN_WIRE_HOST_TIMEOUT = 1,
  ASN_WIRE_SENSOR = 2,
  ASN_WIRE_ENCODER_JUMP = 3,
  ASN_WIRE_OVER_TORQUE = 4,
  ASN_WIRE_BAD_FRAMES = 5,
  ASN_WIRE_INTERNAL = 6
};

/* The DeviceFault a cause is sent as (index: the cause). */
#define ASN_WIRE_FAULT_TABLE                                                        \
  {                                                                                 \
    /* NONE */ ASN_WIRE_INTERNAL, /* POSITION_LIMIT */ ASN_WIRE_SENSOR,               \
    /* VELOCITY_LIMIT */ ASN_WIRE_SENSOR, /* TORQUE_SATURATION */ ASN_WIRE_OVER_TORQUE, \
    /* NONFINITE_COMMAND */ ASN_WIRE_OVER_TORQUE, /* NONFINITE_SENSOR */ ASN_WIRE_SENSOR, \
    /* WATCHDOG */ ASN_WIRE_HOST_TIMEOUT, /* OPERATOR_STOP */ ASN_WIRE_INTERNAL,        \
    /* DEVICE_FAULT */ ASN_WIRE_INTERNAL, /* THERMAL */ ASN_WIRE_INTERNAL,             \
    /* ENCODER_JUMP */ ASN_WIRE_ENCODER_JUMP, /* BAD_FRAMES */ ASN_WIRE_BAD_FRAMES      \
  }

#endif
