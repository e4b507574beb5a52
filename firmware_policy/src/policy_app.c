/**
 * policy_app.c - SAFE-GIL onboard behaviour-cloning policy as a Crazyflie app.
 *
 * Every 10 ms (100 Hz) the app reads the state estimate (stateEstimate.*) and the 8-zone ToF row
 * of its own VL53L5CX driver (tof_vl53l5cx.c, also logged as tofrow.d0..d7 in mm), runs the
 * generated policy (policy_command: features with the ToF memory, forward pass, angle cap, input and
 * output checks; the memory is emptied each time the policy is enabled)
 * and sends an attitude setpoint with height hold (as a zdistance setpoint: roll, pitch absolute,
 * yaw rate 0, z absolute) through commanderSetSetpoint. In the same loop it runs the on-board
 * guidance (guide_app.c) when that is built in and switched on.
 *
 * Param group safegil:
 *   enable    uint8  0 = off (the radio flies), 1 = the policy flies (take off first!)
 *   maxAngle  float  roll/pitch cap, deg (default 15; at most POLICY_ANGLE_LIMIT_DEG)
 *   height    float  height setpoint, m (default 0.5, kept within [0.1, 1.5])
 *   layout    uint32 read-only: POLICY_INPUT_LAYOUT of policy.h, the policy's input layout (the logs,
 *                    sources and features it reads, in order), which `safegil preflight --policy C_DIR`
 *                    compares with the exported folder the pilot means to fly
 *   inputs    uint8  read-only: POLICY_INPUT_DIM, the number of inputs
 * Log group safegil: in0..inK (the policy input), out0, out1 (raw roll, pitch, deg, user sense),
 *   roll, pitch (the setpoint sent, deg, pitch in the firmware's wire sense), valid (0: fallback),
 *   fallbacks (count), us (time of one policy_command, microseconds).
 *
 * Fallback: when an input is not finite, the ToF row is not fresh (sensor starting, absent or
 * silent), or the output is not finite, the app sends level hover (roll = pitch = 0) at the set
 * height.
 * Disabling hands control back to the radio at once (commanderRelaxPriority).
 */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "app.h"
#include "FreeRTOS.h"
#include "task.h"
#include "commander.h"
#include "debug.h"
#include "log.h"
#include "param.h"
#include "usec_time.h"

#include "guide_app.h"
#include "policy.h"
#include "tof_vl53l5cx.h"

#define DEBUG_MODULE "SAFEGIL"
#define PERIOD_MS 10
#define HEIGHT_MIN_M 0.1f
#define HEIGHT_MAX_M 1.5f

static uint8_t enable = 0;
static float maxAngle = 15.0f;
static float height = 0.5f;

static policy_io_t io;
static policy_memory_t memory;        /* the ToF memory (policy.h), emptied each time the policy takes over */
static uint8_t valid = 0;
static uint32_t fallbacks = 0;
static uint16_t inferenceUs = 0;

#ifndef POLICY_INPUT_LAYOUT
#error "policy.h was exported by an older safegil (no POLICY_INPUT_LAYOUT): re-export it with safegil export RUN --c DIR"
#endif
/* Read-only parameters: what a client reads to tell which policy this firmware carries. */
static uint32_t layout = POLICY_INPUT_LAYOUT;
static uint8_t inputs = POLICY_INPUT_DIM;

#if POLICY_TOF_ZONES != TOFROW_ZONES
#error "policy.h and tofrow.h disagree on the number of ToF zones; regenerate policy.c with safegil export"
#endif

static const char *const stateNames[POLICY_STATE_DIM] = POLICY_STATE_LOG_NAMES;

static void levelHover(setpoint_t *sp, float z)
{
  memset(sp, 0, sizeof(*sp));
  sp->mode.z = modeAbs;
  sp->position.z = z;
  sp->mode.yaw = modeVelocity;
  sp->attitudeRate.yaw = 0.0f;
  sp->mode.roll = modeAbs;
  sp->mode.pitch = modeAbs;
  sp->attitude.roll = 0.0f;
  sp->attitude.pitch = 0.0f;
}

void appMain()
{
  static setpoint_t setpoint;
  logVarId_t stateIds[POLICY_STATE_DIM];
  bool stateOk = true, wasEnabled = false;
  float stateLog[POLICY_STATE_DIM] = {0};
  uint16_t tofMm[POLICY_TOF_ZONES];
  TickType_t lastWake;
  int k;

  tofVl53l5cxStart();
  vTaskDelay(M2T(1000));
  for (k = 0; k < POLICY_STATE_DIM; ++k) {
    stateIds[k] = logGetVarId(POLICY_STATE_LOG_GROUP, stateNames[k]);
    stateOk = stateOk && logVarIdIsValid(stateIds[k]);
  }
  DEBUG_PRINT("policy %d inputs, %d multiply-adds; state %s\n", POLICY_INPUT_DIM, POLICY_MACS,
              stateOk ? "ok" : "MISSING (policy falls back to level hover)");

  lastWake = xTaskGetTickCount();
  while (1) {
    vTaskDelayUntil(&lastWake, M2T(PERIOD_MS));
    if (stateOk && (enable || guideAppWanted())) {
      for (k = 0; k < POLICY_STATE_DIM; ++k) {
        stateLog[k] = logGetFloat(stateIds[k]);
      }
    }
    guideAppStep(stateOk ? stateLog : NULL);
    if (!enable) {
      if (wasEnabled) {
        commanderRelaxPriority();          /* the radio's setpoints rule again */
        wasEnabled = false;
      }
      continue;
    }
    if (!wasEnabled) {
      policy_memory_reset(&memory);
    }
    wasEnabled = true;
    float z = height;
    if (!(z >= HEIGHT_MIN_M)) {
      z = HEIGHT_MIN_M;                    /* also catches NaN */
    } else if (z > HEIGHT_MAX_M) {
      z = HEIGHT_MAX_M;
    }
    levelHover(&setpoint, z);
    if (stateOk && tofVl53l5cxLatest(tofMm)) {
      uint64_t t0 = usecTimestamp();
      valid = (uint8_t)policy_command(stateLog, tofMm, maxAngle, &memory, &io);
      uint64_t dt = usecTimestamp() - t0;
      inferenceUs = dt > 65535u ? 65535u : (uint16_t)dt;
    } else {
      valid = 0;
    }
    if (valid) {
      setpoint.attitude.roll = io.roll_deg;
      setpoint.attitude.pitch = io.wire_pitch_deg;   /* firmware sense: nose up positive */
    } else {
      fallbacks++;
    }
    commanderSetSetpoint(&setpoint, COMMANDER_PRIORITY_EXTRX);
  }
}

PARAM_GROUP_START(safegil)
PARAM_ADD(PARAM_UINT8, enable, &enable)
PARAM_ADD(PARAM_FLOAT, maxAngle, &maxAngle)
PARAM_ADD(PARAM_FLOAT, height, &height)
PARAM_ADD(PARAM_UINT32 | PARAM_RONLY, layout, &layout)
PARAM_ADD(PARAM_UINT8 | PARAM_RONLY, inputs, &inputs)
PARAM_GROUP_STOP(safegil)

LOG_GROUP_START(safegil)
#define SAFEGIL_LOG_IN(k) LOG_ADD(LOG_FLOAT, in##k, &io.in[k])
#if POLICY_INPUT_DIM > 0
SAFEGIL_LOG_IN(0)
#endif
#if POLICY_INPUT_DIM > 1
SAFEGIL_LOG_IN(1)
#endif
#if POLICY_INPUT_DIM > 2
SAFEGIL_LOG_IN(2)
#endif
#if POLICY_INPUT_DIM > 3
SAFEGIL_LOG_IN(3)
#endif
#if POLICY_INPUT_DIM > 4
SAFEGIL_LOG_IN(4)
#endif
#if POLICY_INPUT_DIM > 5
SAFEGIL_LOG_IN(5)
#endif
#if POLICY_INPUT_DIM > 6
SAFEGIL_LOG_IN(6)
#endif
#if POLICY_INPUT_DIM > 7
SAFEGIL_LOG_IN(7)
#endif
#if POLICY_INPUT_DIM > 8
SAFEGIL_LOG_IN(8)
#endif
#if POLICY_INPUT_DIM > 9
SAFEGIL_LOG_IN(9)
#endif
#if POLICY_INPUT_DIM > 10
SAFEGIL_LOG_IN(10)
#endif
#if POLICY_INPUT_DIM > 11
SAFEGIL_LOG_IN(11)
#endif
#if POLICY_INPUT_DIM > 12
SAFEGIL_LOG_IN(12)
#endif
#if POLICY_INPUT_DIM > 13
SAFEGIL_LOG_IN(13)
#endif
#if POLICY_INPUT_DIM > 14
SAFEGIL_LOG_IN(14)
#endif
#if POLICY_INPUT_DIM > 15
SAFEGIL_LOG_IN(15)
#endif
#if POLICY_INPUT_DIM > 16
SAFEGIL_LOG_IN(16)
#endif
#if POLICY_INPUT_DIM > 17
SAFEGIL_LOG_IN(17)
#endif
#if POLICY_INPUT_DIM > 18
SAFEGIL_LOG_IN(18)
#endif
#if POLICY_INPUT_DIM > 19
SAFEGIL_LOG_IN(19)
#endif
LOG_ADD(LOG_FLOAT, out0, &io.out[0])
LOG_ADD(LOG_FLOAT, out1, &io.out[1])
LOG_ADD(LOG_FLOAT, roll, &io.roll_deg)
LOG_ADD(LOG_FLOAT, pitch, &io.wire_pitch_deg)
LOG_ADD(LOG_UINT8, valid, &valid)
LOG_ADD(LOG_UINT32, fallbacks, &fallbacks)
LOG_ADD(LOG_UINT16, us, &inferenceUs)
LOG_GROUP_STOP(safegil)
