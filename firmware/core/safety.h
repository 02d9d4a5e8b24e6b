/*
 * safety.h - the safety layer: the last step before a board's ACTION (trainer/safety.py is the
 * batched form, and the one the tests hold this to).
 *
 * The command (u, w) moves the robot, in its body frame, to s = u L (cos w dtheta, sin w dtheta)
 * (turn first, then at most L = v_max dt along the new heading).  From the SENSE alone (no
 * message), the command is kept when it is safe, else replaced by the nearest safe one of a fixed
 * candidate list:
 *   safe     for every sensed neighbour j nearer than POLICY_SAFETY_CHECK_RANGE:
 *              |p_j - s| >= R  when |p_j| >= R,   p_j . s <= 0  when |p_j| < R,
 *            R = POLICY_SAFETY_RADIUS = contact distance + L / 2 (trainer/safety.py STEP_SHARE).  Two
 *            boards already inside R never close in; two that both keep this touch only when both
 *            drive straight at each other at full speed (with R = contact + L they never would, but
 *            a gap between two robots must then be a contact distance + 2 L wide to pass, and the
 *            team forms less often).  Turning on the spot (u = 0) is always safe.
 *   nearest  least (u_k - u)^2 + POLICY_SAFETY_TURN_COST (w_k - w)^2, the first of a tie, over the
 *            candidates in order: the command's own turn with every u of the U grid, then every turn
 *            of the W grid with every u of the U grid.
 * Cost: one check per near neighbour when the command is safe (the usual case); otherwise at most
 * (1 + W) x U candidates (70) x the near neighbours.  No state: the caller's SENSE list in, the
 * filtered action out.
 */
#ifndef SAFETY_H
#define SAFETY_H

#include "obs.h"

/* Filter action[2] (u, w, clamped to [-1, 1]) against nbr[0..n): returns 1 when it was replaced. */
int safety_filter(const obs_nbr_t *nbr, int n, float action[2]);

#endif /* SAFETY_H */
