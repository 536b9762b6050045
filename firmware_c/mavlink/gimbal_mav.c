/* MAVLink Gimbal Protocol v2 gimbal device (gimbal_mav.h, docs/mavlink.md). */
#include "gimbal_mav.h"

#include <math.h>
#include <string.h>

#include "common/mavlink.h"

#define STX_V1 0xFEu
#define STX_V2 0xFDu
#define V1_HEADER 6u
#define V2_HEADER 10u
#define CHECKSUM 2u

/* The messages the device takes: id, the payload's length (MAVLink 2 may send it shorter, with
 * its trailing zeros cut), the checksum's seed. */
typedef struct {
  uint32_t id;
  uint8_t len, crc_extra;
} msg_kind;

static const msg_kind KINDS[] = {
    {MAVLINK_MSG_ID_HEARTBEAT, MAVLINK_MSG_ID_HEARTBEAT_LEN, MAVLINK_MSG_ID_HEARTBEAT_CRC},
    {MAVLINK_MSG_ID_COMMAND_LONG, MAVLINK_MSG_ID_COMMAND_LONG_LEN, MAVLINK_MSG_ID_COMMAND_LONG_CRC},
    {MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE, MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE_LEN,
     MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE_CRC}};
#define N_KINDS (sizeof KINDS / sizeof KINDS[0])

/* the longest of them, signed, fits the parser's buffer */
typedef char frame_max_fits[(V2_HEADER + MAVLINK_MSG_ID_COMMAND_LONG_LEN + CHECKSUM +
                             MAVLINK_SIGNATURE_BLOCK_LEN) <= GIMBAL_MAV_FRAME_MAX ? 1 : -1];

static const msg_kind *kind_of(uint32_t id) {
  size_t i;
  for (i = 0; i < N_KINDS; ++i)
    if (KINDS[i].id == id) return &KINDS[i];
  return 0;
}

void gimbal_mav_init(gimbal_mav *m, uint8_t sysid) {
  memset(m, 0, sizeof *m);
  m->sysid = sysid;
  m->compid = (uint8_t)GIMBAL_MAV_COMPID;
  m->model_name = "gimbalgen";
  m->status_interval_ms = GIMBAL_MAV_STATUS_MS_DEFAULT;
}

/* ---- receiving ----------------------------------------------------------------------------- */

/* The length of the frame starting at b[0] (a start byte) once its header has arrived: 0 while
 * it has not, -1 when it is no frame the device takes (an unknown message or incompatibility
 * flag, or a payload longer than the message's). */
static int frame_length(const uint8_t *b, size_t n) {
  const msg_kind *k;
  if (b[0] == STX_V2) {
    if (n < V2_HEADER) return 0;
    if ((b[2] & ~MAVLINK_IFLAG_SIGNED) != 0u) return -1;
    k = kind_of((uint32_t)b[7] | (uint32_t)b[8] << 8 | (uint32_t)b[9] << 16);
    if (k == 0 || b[1] == 0u || b[1] > k->len) return -1;
    return (int)(V2_HEADER + b[1] + CHECKSUM +
                 ((b[2] & MAVLINK_IFLAG_SIGNED) != 0u ? MAVLINK_SIGNATURE_BLOCK_LEN : 0u));
  }
  if (n < V1_HEADER) return 0;
  k = kind_of(b[5]);               /* MAVLink 1: the payload is never cut */
  if (k == 0 || k->id > 255u || b[1] != k->len) return -1;
  return (int)(V1_HEADER + b[1] + CHECKSUM);
}

static int checksum_ok(const uint8_t *b) {
  const size_t header = b[0] == STX_V2 ? V2_HEADER : V1_HEADER;
  const size_t end = header + b[1];
  const msg_kind *k = kind_of(b[0] == STX_V2 ? ((uint32_t)b[7] | (uint32_t)b[8] << 8 |
                                                (uint32_t)b[9] << 16)
                                             : b[5]);
  uint16_t crc = crc_calculate(b + 1, (uint16_t)(end - 1u));
  crc_accumulate(k->crc_extra, &crc);
  return b[end] == (uint8_t)(crc & 0xFFu) && b[end + 1u] == (uint8_t)(crc >> 8);
}

/* The frame's payload in a mavlink_message_t, zero-filled to the message's length (MAVLink 2's
 * cut trailing zeros), for the generated decoders. */
static void to_message(const uint8_t *b, mavlink_message_t *msg) {
  const int v2 = b[0] == STX_V2;
  const uint32_t id = v2 ? ((uint32_t)b[7] | (uint32_t)b[8] << 8 | (uint32_t)b[9] << 16) : b[5];
  const msg_kind *k = kind_of(id);
  memset(msg->payload64, 0, k->len);
  memcpy(msg->payload64, b + (v2 ? V2_HEADER : V1_HEADER), b[1]);
  msg->len = k->len;
  msg->msgid = id & 0xFFFFFFu;
  msg->sysid = b[v2 ? 5 : 3];
  msg->compid = b[v2 ? 6 : 4];
}

static int for_me(const gimbal_mav *m, uint8_t sysid, uint8_t compid) {
  return (sysid == m->sysid || sysid == 0u) && (compid == m->compid || compid == 0u);
}

/* A message id carried in a command's float parameter (NaN and fractions are none). */
static int message_id(float p, uint32_t *id) {
  if (!(p >= 0.0f && p <= 16777215.0f)) return 0;
  *id = (uint32_t)p;
  return (float)*id == p;
}

static uint8_t request_message(gimbal_mav *m, float p1) {
  uint32_t id;
  if (!message_id(p1, &id)) return MAV_RESULT_DENIED;
  if (id == MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION) m->info_due = 1;
  else if (id == MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS) m->status_due = 1;
  else if (id == MAVLINK_MSG_ID_HEARTBEAT) m->heartbeat_sent = 0;
  else return MAV_RESULT_DENIED;
  return MAV_RESULT_ACCEPTED;
}

/* The status stream's interval: 0 the default, 5-50 Hz; the device does not stop it (-1). */
static uint8_t set_interval(gimbal_mav *m, float p1, float p2) {
  uint32_t id;
  if (!message_id(p1, &id) || id != MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS)
    return MAV_RESULT_DENIED;
  if (p2 == 0.0f) {
    m->status_interval_ms = GIMBAL_MAV_STATUS_MS_DEFAULT;
    return MAV_RESULT_ACCEPTED;
  }
  if (!(p2 >= 1000.0f * (float)GIMBAL_MAV_STATUS_MS_MIN &&
        p2 <= 1000.0f * (float)GIMBAL_MAV_STATUS_MS_MAX))
    return MAV_RESULT_DENIED;
  m->status_interval_ms = (uint16_t)(p2 / 1000.0f + 0.5f);
  return MAV_RESULT_ACCEPTED;
}

static void on_command(gimbal_mav *m, const mavlink_message_t *msg) {
  mavlink_command_long_t c;
  mavlink_msg_command_long_decode(msg, &c);
  if (!for_me(m, c.target_system, c.target_component)) return;
  if (c.command == MAV_CMD_REQUEST_MESSAGE) m->ack_result = request_message(m, c.param1);
  else if (c.command == MAV_CMD_SET_MESSAGE_INTERVAL)
    m->ack_result = set_interval(m, c.param1, c.param2);
  else m->ack_result = MAV_RESULT_UNSUPPORTED;
  m->ack_due = 1;             /* one ack pending: a later command's replaces it */
  m->ack_command = c.command;
  m->ack_sysid = msg->sysid;
  m->ack_compid = msg->compid;
}

static void on_set_attitude(gimbal_mav *m, const mavlink_message_t *msg) {
  mavlink_gimbal_device_set_attitude_t a;
  const uint16_t both = GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME |
                        GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME;
  int i;
  mavlink_msg_gimbal_device_set_attitude_decode(msg, &a);
  if (!for_me(m, a.target_system, a.target_component)) return;
  if ((a.flags & both) == both) {
    m->rx_rejected++;
    return;
  }
  m->mgr_sysid = msg->sysid;
  m->mgr_compid = msg->compid;
  if ((a.flags & (GIMBAL_DEVICE_FLAGS_RETRACT | GIMBAL_DEVICE_FLAGS_NEUTRAL)) != 0u) {
    if (!m->neutral) m->target_new = 1;   /* a recenter, once */
    m->neutral = 1;
    return;
  }
  m->neutral = 0;
  m->target_flags = a.flags;
  for (i = 0; i < 4; ++i) m->target_q[i] = a.q[i];
  m->target_rate[0] = a.angular_velocity_x;
  m->target_rate[1] = a.angular_velocity_y;
  m->target_rate[2] = a.angular_velocity_z;
  m->target_new = 1;
}

static void dispatch(gimbal_mav *m, const uint8_t *b) {
  mavlink_message_t msg;
  to_message(b, &msg);
  m->rx_frames++;
  if (msg.msgid == MAVLINK_MSG_ID_COMMAND_LONG) on_command(m, &msg);
  else if (msg.msgid == MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE) on_set_attitude(m, &msg);
}

/* Drop the candidate's start byte and go on from the next start byte already read. */
static void resync(gimbal_mav *m) {
  uint8_t i = 1;
  while (i < m->rx_n && m->rx[i] != STX_V1 && m->rx[i] != STX_V2) ++i;
  m->rx_skipped += i;
  memmove(m->rx, m->rx + i, (size_t)(m->rx_n - i));
  m->rx_n = (uint8_t)(m->rx_n - i);
}

static void rx_byte(gimbal_mav *m, uint8_t c) {
  if (m->rx_n == 0u && c != STX_V1 && c != STX_V2) {
    m->rx_skipped++;
    return;
  }
  m->rx[m->rx_n++] = c;
  while (m->rx_n > 0u) {
    const int len = frame_length(m->rx, m->rx_n);
    if (len == 0 || (len > 0 && (size_t)len > m->rx_n)) return;   /* more to come */
    if (len > 0 && checksum_ok(m->rx)) {
      dispatch(m, m->rx);
      m->rx_n = 0;                    /* len == rx_n: the frame was the whole buffer */
      return;
    }
    if (len > 0) m->rx_bad_crc++;
    resync(m);
  }
}

void gimbal_mav_rx(gimbal_mav *m, const uint8_t *data, size_t n) {
  size_t i;
  for (i = 0; i < n; ++i) rx_byte(m, data[i]);
}

void gimbal_mav_operator(gimbal_mav *m, gimbal_follow_input *in) {
  uint16_t f;
  int i, yaw_vehicle;
  if (!m->target_new) return;
  m->target_new = 0;
  if (m->neutral) {
    in->command |= GIMBAL_FOLLOW_RECENTER;
    return;
  }
  f = m->target_flags;
  /* the frame rules of GIMBAL_DEVICE_SET_ATTITUDE, the legacy YAW_LOCK one included */
  if ((f & GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME) != 0u) yaw_vehicle = 1;
  else if ((f & GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) != 0u) yaw_vehicle = 0;
  else yaw_vehicle = (f & GIMBAL_DEVICE_FLAGS_YAW_LOCK) == 0u;
  for (i = 0; i < 4; ++i) in->ext_q[i] = (gimbal_real)m->target_q[i];
  for (i = 0; i < 3; ++i) in->ext_rate[i] = (gimbal_real)m->target_rate[i];
  in->command |= GIMBAL_FOLLOW_EXT_NEW;
  if (yaw_vehicle) in->command |= GIMBAL_FOLLOW_EXT_YAW_VEHICLE;
  if ((f & GIMBAL_DEVICE_FLAGS_PITCH_LOCK) == 0u) in->command |= GIMBAL_FOLLOW_EXT_PITCH_VEHICLE;
  if ((f & GIMBAL_DEVICE_FLAGS_ROLL_LOCK) == 0u) in->command |= GIMBAL_FOLLOW_EXT_ROLL_VEHICLE;
}

/* ---- sending ------------------------------------------------------------------------------- */

static int heartbeat_due(const gimbal_mav *m, uint32_t now_ms) {
  return !m->heartbeat_sent || now_ms - m->last_heartbeat_ms >= GIMBAL_MAV_HEARTBEAT_MS;
}

static int status_due(const gimbal_mav *m, uint32_t now_ms) {
  return m->status_due || !m->status_sent ||
         now_ms - m->last_status_ms >= (uint32_t)m->status_interval_ms;
}

int gimbal_mav_tx_due(const gimbal_mav *m, uint32_t now_ms) {
  return m->ack_due || m->info_due || heartbeat_due(m, now_ms) || status_due(m, now_ms);
}

static void name32(char dst[32], const char *src) {
  size_t i = 0;
  memset(dst, 0, 32);
  while (src != 0 && i < 32u && src[i] != '\0') {
    dst[i] = src[i];
    ++i;
  }
}

#define CAP_FLAGS (GIMBAL_DEVICE_CAP_FLAGS_HAS_NEUTRAL | GIMBAL_DEVICE_CAP_FLAGS_HAS_ROLL_AXIS | \
                   GIMBAL_DEVICE_CAP_FLAGS_HAS_ROLL_FOLLOW | GIMBAL_DEVICE_CAP_FLAGS_HAS_ROLL_LOCK | \
                   GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS | GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_FOLLOW | \
                   GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK | GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS | \
                   GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW | GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK)

#define SOFTWARE_FAULTS (GIMBAL_STATUS_INPUT_NONFINITE | GIMBAL_STATUS_NONUNIT | \
                         GIMBAL_STATUS_TAU_NONFINITE | GIMBAL_STATUS_BAD_PARAMS | \
                         GIMBAL_MEKF_REINIT | GIMBAL_MEKF_DIVERGED | GIMBAL_MEKF_DEGRADED | \
                         GIMBAL_MEKF_FAULT_OMEGA0 | GIMBAL_MEKF_FAULT_OMEGA3 | \
                         GIMBAL_MEKF_FAULT_ACC0 | GIMBAL_MEKF_FAULT_ACC3 | GIMBAL_MEKF_FROZEN)

uint32_t gimbal_mav_failure_flags(const gimbal_mav *m, const gimbal_mav_report *r) {
  uint32_t f = 0;
  if ((r->follow_status & GIMBAL_FOLLOW_PITCH_LIMIT) != 0u)
    f |= GIMBAL_DEVICE_ERROR_FLAGS_AT_PITCH_LIMIT;
  if ((r->status & (GIMBAL_MEKF_REJECT_Q | GIMBAL_MEKF_FAULT_Q)) != 0u)
    f |= GIMBAL_DEVICE_ERROR_FLAGS_ENCODER_ERROR;
  /* the protocol has no flag for an IMU: its faults, and a lost estimate, are the software's */
  if ((r->status & SOFTWARE_FAULTS) != 0u ||
      (r->follow_status & (GIMBAL_FOLLOW_CORRUPT | GIMBAL_FOLLOW_BAD_PARAMS)) != 0u)
    f |= GIMBAL_DEVICE_ERROR_FLAGS_SOFTWARE_ERROR;
  if ((r->follow_status & (GIMBAL_FOLLOW_HOLD | GIMBAL_FOLLOW_EXT_REJECTED)) != 0u)
    f |= GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR;
  if ((r->status & GIMBAL_MEKF_NOT_READY) != 0u || r->calibrating)
    f |= GIMBAL_DEVICE_ERROR_FLAGS_CALIBRATION_RUNNING;
  if (m->mgr_sysid == 0u) f |= GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER;
  return f;
}

uint16_t gimbal_mav_device_flags(const gimbal_mav *m, const gimbal_mav_report *r) {
  const uint16_t lock_bits = GIMBAL_DEVICE_FLAGS_ROLL_LOCK | GIMBAL_DEVICE_FLAGS_PITCH_LOCK |
                             GIMBAL_DEVICE_FLAGS_YAW_LOCK;
  uint16_t f = GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME;
  if ((r->follow_status & GIMBAL_FOLLOW_EXTERNAL) != 0u) f |= m->target_flags & lock_bits;
  else if (r->mode == GIMBAL_FOLLOW_MODE_LOCK) f |= lock_bits;
  else if (r->mode == GIMBAL_FOLLOW_MODE_PAN)
    f |= GIMBAL_DEVICE_FLAGS_ROLL_LOCK | GIMBAL_DEVICE_FLAGS_PITCH_LOCK;
  else if (r->mode == GIMBAL_FOLLOW_MODE_PAN_TILT) f |= GIMBAL_DEVICE_FLAGS_ROLL_LOCK;
  if ((r->follow_status & GIMBAL_FOLLOW_RECENTERING) != 0u) f |= GIMBAL_DEVICE_FLAGS_NEUTRAL;
  return f;
}

size_t gimbal_mav_tx(gimbal_mav *m, uint32_t now_ms, const gimbal_mav_report *r, uint8_t *buf,
                     size_t cap) {
  mavlink_message_t msg;
  mavlink_status_t st;
  if (cap < GIMBAL_MAV_TX_MAX || !gimbal_mav_tx_due(m, now_ms)) return 0;
  memset(&st, 0, sizeof st);
  st.current_tx_seq = m->tx_seq;
  if (m->ack_due) {
    m->ack_due = 0;
    mavlink_msg_command_ack_pack_status(m->sysid, m->compid, &st, &msg, m->ack_command,
                                        m->ack_result, 0, 0, m->ack_sysid, m->ack_compid);
  } else if (m->info_due) {
    char vendor[32], model[32], custom[32];
    m->info_due = 0;
    name32(vendor, "gimbalgen");
    name32(model, m->model_name);
    name32(custom, "");
    mavlink_msg_gimbal_device_information_pack_status(
        m->sysid, m->compid, &st, &msg, now_ms, vendor, model, custom,
        (uint32_t)GIMBALGEN_ABI_VERSION << 8, 0u, 0u, (uint16_t)CAP_FLAGS, 0u, NAN, NAN,
        (float)r->pitch_min, (float)r->pitch_max, NAN, NAN, 0u, (uint32_t)CAP_FLAGS);
  } else if (heartbeat_due(m, now_ms)) {
    m->heartbeat_sent = 1;
    m->last_heartbeat_ms = now_ms;
    mavlink_msg_heartbeat_pack_status(m->sysid, m->compid, &st, &msg, MAV_TYPE_GIMBAL,
                                      MAV_AUTOPILOT_INVALID, 0u, 0u,
                                      r->ready ? MAV_STATE_ACTIVE : MAV_STATE_STANDBY);
  } else {
    float q[4];
    int i;
    /* on the interval's grid, so that the rate holds; a late one starts the grid again */
    const uint32_t iv = m->status_interval_ms;
    m->last_status_ms = m->status_sent && now_ms - m->last_status_ms < 2u * iv
                            ? m->last_status_ms + iv : now_ms;
    m->status_sent = 1;
    m->status_due = 0;
    for (i = 0; i < 4; ++i) q[i] = (float)r->q[i];
    mavlink_msg_gimbal_device_attitude_status_pack_status(
        m->sysid, m->compid, &st, &msg, m->mgr_sysid, m->mgr_compid, now_ms,
        gimbal_mav_device_flags(m, r), q, (float)r->rate[0], (float)r->rate[1],
        (float)r->rate[2], gimbal_mav_failure_flags(m, r), (float)r->delta_yaw, NAN, 0u);
  }
  m->tx_seq = st.current_tx_seq;
  return mavlink_msg_to_send_buffer(buf, &msg);
}
