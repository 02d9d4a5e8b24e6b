/*
 * channel_turns.h - a board's use of the one shared radio channel (spec/channel.py): how long each
 * layer waits for a team of n, and when, after its stage, the board hands each layer's frame to the
 * radio (its turn), so a team whose stages end together does not contend in one instant.
 *
 * Whole microseconds from the generated channel.h (the preset the port picks and the export's frame
 * size); tests/test_channel.py holds these equal to spec/channel.py's, which hil_sim/channel.py
 * simulates.
 */
#ifndef CHANNEL_TURNS_H
#define CHANNEL_TURNS_H

#include <stdint.h>

/* Layer `layer`'s window (the board's layer timeout) for a team of n, us. */
uint32_t channel_window_us(int layer, unsigned n);

/* How long board `id` of a team of n holds its frame of `layer` after that layer's round starts:
 * layer 0's round starts when stage a is done, layer 1's channel_layer1_round_us() after that. */
uint32_t channel_hold_us(int layer, unsigned n, unsigned id);

uint32_t channel_layer1_round_us(unsigned n);

#endif /* CHANNEL_TURNS_H */
