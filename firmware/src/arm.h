/*
 * The arm: six joints moved along timed straight-line trajectories in joint space, one servo
 * write per joint every 20 ms (50 Hz) while moving, and the five primitives of trackd/actions.py.
 */
#ifndef TRACKD_FW_ARM_H
#define TRACKD_FW_ARM_H

#include <stdint.h>

#define ARM_JOINTS 6
#define ARM_PRIMITIVES 5
#define ARM_STEP_MS 20
#define ARM_MAX_TENTHS 1800

struct arm_primitive {
    uint16_t joints[ARM_JOINTS]; /* tenths of a degree */
    uint16_t moving_ms;
};

/* Index 0 middle, 1 back, 2 recover-left, 3 recover-right, 4 deliver. */
extern const struct arm_primitive arm_primitives[ARM_PRIMITIVES];

void arm_init(void);
/* Start a straight line in joint space from the pose last written; the writes follow in
 * arm_update, on their 20 ms grid. */
void arm_move(const uint16_t target[ARM_JOINTS], uint16_t moving_ms, uint32_t now);
void arm_start_primitive(uint8_t index, uint32_t now);
/* Stop: the arm holds the pose last written (no write; at most one 20 ms step behind). */
void arm_hold(uint32_t now);
void arm_update(uint32_t now);
uint8_t arm_moving(void);
/* 0 after a servo write the driver did not acknowledge, 1 after an acknowledged one. */
uint8_t arm_ok(void);
uint16_t arm_joint(uint8_t joint);

#endif
