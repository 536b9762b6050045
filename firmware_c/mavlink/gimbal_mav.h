/* gimbalgen firmware: a MAVLink Gimbal Protocol v2 gimbal device (docs/mavlink.md).
 *
 * Caller-owned state, no heap, no hidden state; portable C99 on the MAVLink C headers that
 * pymavlink's mavgen writes at build time (firmware_c/Makefile). The application feeds it the
 * link's bytes (gimbal_mav_rx), takes the external target out of it into the set-point
 * generator's input (gimbal_mav_operator) and lets it write its frames (gimbal_mav_tx): a
 * HEARTBEAT at 1 Hz, GIMBAL_DEVICE_ATTITUDE_STATUS at status_interval_ms, and the replies to
 * MAV_CMD_REQUEST_MESSAGE and MAV_CMD_SET_MESSAGE_INTERVAL (a COMMAND_ACK, and
 * GIMBAL_DEVICE_INFORMATION). */
#ifndef GIMBAL_MAV_H
#define GIMBAL_MAV_H

#include <stddef.h>
#include <stdint.h>

#include "gimbal.h"

#define GIMBAL_MAV_COMPID 154u           /* MAV_COMP_ID_GIMBAL */
/* The longest frame the device takes: a signed MAVLink 2 COMMAND_LONG (10 header + 33 payload
 * + 2 checksum + 13 signature bytes). Anything longer is not for it. */
#define GIMBAL_MAV_FRAME_MAX 58u
/* gimbal_mav_tx's buffer: one frame of any length (MAVLINK_MAX_PACKET_LEN). */
#define GIMBAL_MAV_TX_MAX 280u
#define GIMBAL_MAV_STATUS_MS_DEFAULT 100u  /* 10 Hz */
#define GIMBAL_MAV_STATUS_MS_MIN 20u       /* 50 Hz */
#define GIMBAL_MAV_STATUS_MS_MAX 200u      /* 5 Hz */
#define GIMBAL_MAV_HEARTBEAT_MS 1000u

/* What the device reports, filled by the application when gimbal_mav_tx_due says a frame is
 * due. */
typedef struct {
  gimbal_real q[4];          /* gimbal_follow_report: the camera in the vehicle frame */
  gimbal_real rate[3];       /* its body rates, x roll, y pitch, z yaw [rad/s] */
  gimbal_real delta_yaw;     /* the handle's heading [rad] */
  uint32_t status;           /* the tick's GIMBAL_STATUS_* and GIMBAL_MEKF_* flags */
  uint32_t follow_status;    /* the set-point generator's GIMBAL_FOLLOW_* flags */
  uint32_t mode;             /* the operator's GIMBAL_FOLLOW_MODE_* */
  uint8_t ready;             /* 1: stabilising (HEARTBEAT MAV_STATE_ACTIVE), 0: starting up */
  uint8_t calibrating;       /* 1 while the camera identification runs */
  gimbal_real pitch_min, pitch_max; /* the set-point's pitch range [rad] (INFORMATION) */
} gimbal_mav_report;

typedef struct {
  uint8_t sysid, compid;     /* this device's ids (gimbal_mav_init: the given one, 154) */
  const char *model_name;    /* GIMBAL_DEVICE_INFORMATION's model name (<= 32 chars) */
  /* the byte parser: the frame being read, from its start byte on */
  uint8_t rx[GIMBAL_MAV_FRAME_MAX];
  uint8_t rx_n;
  uint8_t tx_seq;
  /* the gimbal manager: the sender of the last accepted SET_ATTITUDE (0: none yet) */
  uint8_t mgr_sysid, mgr_compid;
  /* replies due */
  uint8_t info_due, status_due, ack_due, ack_result, ack_sysid, ack_compid;
  uint16_t ack_command;
  uint16_t status_interval_ms;
  uint32_t last_heartbeat_ms, last_status_ms;
  uint8_t heartbeat_sent, status_sent;
  /* the last accepted SET_ATTITUDE, until gimbal_mav_operator takes it */
  uint8_t target_new;
  uint8_t neutral;           /* 1 while the manager asks for RETRACT or NEUTRAL */
  uint16_t target_flags;     /* its flags */
  float target_q[4], target_rate[3];
  /* counters (wrap around) */
  uint32_t rx_frames;        /* frames accepted (checksum good, for this device's messages) */
  uint32_t rx_bad_crc;       /* frame candidates with a bad checksum */
  uint32_t rx_skipped;       /* bytes outside any frame the device takes */
  uint32_t rx_rejected;      /* SET_ATTITUDE frames refused (both YAW_IN flags) */
} gimbal_mav;

void gimbal_mav_init(gimbal_mav *m, uint8_t sysid);
/* The link's bytes, in order, as they arrived: any garbage, truncated frames, false start bytes
 * or bad checksums only cost the frames they overlap (the parser starts again at the next start
 * byte after each failed candidate, among the bytes it has already read). */
void gimbal_mav_rx(gimbal_mav *m, const uint8_t *data, size_t n);
/* The external target into the set-point generator's input, once per accepted frame: ext_q,
 * ext_rate and GIMBAL_FOLLOW_EXT_NEW with the vehicle-frame bits of its flags, or
 * GIMBAL_FOLLOW_RECENTER when RETRACT or NEUTRAL arrives. in->command's other bits are kept. */
void gimbal_mav_operator(gimbal_mav *m, gimbal_follow_input *in);
/* 1 when gimbal_mav_tx would write a frame at now_ms (fill the report then). */
int gimbal_mav_tx_due(const gimbal_mav *m, uint32_t now_ms);
/* At most one frame into buf (cap >= GIMBAL_MAV_TX_MAX): a COMMAND_ACK, INFORMATION, the
 * HEARTBEAT or the STATUS, in this order, whichever is due. Returns its length (0: none). */
size_t gimbal_mav_tx(gimbal_mav *m, uint32_t now_ms, const gimbal_mav_report *r, uint8_t *buf,
                     size_t cap);
/* The STATUS's GIMBAL_DEVICE_ERROR_FLAGS_* and GIMBAL_DEVICE_FLAGS_* for a report
 * (docs/mavlink.md has the table). */
uint32_t gimbal_mav_failure_flags(const gimbal_mav *m, const gimbal_mav_report *r);
uint16_t gimbal_mav_device_flags(const gimbal_mav *m, const gimbal_mav_report *r);

#endif /* GIMBAL_MAV_H */
