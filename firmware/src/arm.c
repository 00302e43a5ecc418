#include "arm.h"
#include "hal.h"

const struct arm_primitive arm_primitives[ARM_PRIMITIVES] = {
    {{900, 900, 900, 900, 900, 900}, 1000},    /* middle */
    {{900, 1650, 300, 600, 900, 900}, 1000},   /* back */
    {{1700, 1500, 200, 900, 900, 900}, 1000},  /* recover-left */
    {{100, 1500, 200, 900, 900, 900}, 1000},   /* recover-right */
    {{900, 400, 1200, 1500, 900, 200}, 2500},  /* deliver */
};

static uint16_t from[ARM_JOINTS], to[ARM_JOINTS], pose[ARM_JOINTS];
static uint32_t started, last_step;
static uint16_t duration;
static uint8_t moving, ok;

void arm_init(void)
{
    /* The servos' real pose is unknown at power-up; trajectories start from the middle pose, and
     * nothing is written before the first arm command (nothing moves before the handshake). */
    for (uint8_t j = 0; j < ARM_JOINTS; j++)
        from[j] = to[j] = pose[j] = 900;
    moving = 0;
    ok = 1;
    started = last_step = 0;
    duration = 1;
}

static uint16_t interpolate(uint8_t j, uint32_t elapsed)
{
    if (elapsed >= duration)
        return to[j];
    int32_t delta = (int32_t)to[j] - (int32_t)from[j];
    return (uint16_t)((int32_t)from[j] + delta * (int32_t)elapsed / (int32_t)duration);
}

static void write_pose(void)
{
    /* The first unacknowledged write ends the step: a dead bus costs one timeout, not six. */
    ok = 1;
    for (uint8_t j = 0; j < ARM_JOINTS && ok; j++)
        ok = hal_servo(j, pose[j]);
}

void arm_move(const uint16_t target[ARM_JOINTS], uint16_t moving_ms, uint32_t now)
{
    for (uint8_t j = 0; j < ARM_JOINTS; j++) {
        from[j] = pose[j];
        to[j] = target[j];
    }
    duration = moving_ms ? moving_ms : 1;
    started = now;
    moving = 1;
    /* No write here: servo writes keep to their own 20 ms grid in arm_update, so a burst of arm
     * commands costs no more bus time than one (six I2C writes take about 1 ms). */
}

void arm_start_primitive(uint8_t index, uint32_t now)
{
    if (index < ARM_PRIMITIVES)
        arm_move(arm_primitives[index].joints, arm_primitives[index].moving_ms, now);
}

void arm_hold(uint32_t now)
{
    /* The servos stay at the pose last written (at most one 20 ms step behind the trajectory). */
    (void)now;
    for (uint8_t j = 0; j < ARM_JOINTS; j++)
        from[j] = to[j] = pose[j];
    moving = 0;
}

void arm_update(uint32_t now)
{
    if (!moving || (uint32_t)(now - last_step) < ARM_STEP_MS)
        return;
    last_step = now;
    uint32_t elapsed = now - started;
    for (uint8_t j = 0; j < ARM_JOINTS; j++)
        pose[j] = interpolate(j, elapsed);
    if (elapsed >= duration)
        moving = 0;
    write_pose();
}

uint8_t arm_moving(void) { return moving; }
uint8_t arm_ok(void) { return ok; }
uint16_t arm_joint(uint8_t joint) { return joint < ARM_JOINTS ? pose[joint] : 0; }
