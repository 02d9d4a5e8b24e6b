/*
 * channel_turns.c - a board's windows and turns on the shared channel (channel_turns.h).
 */
#include "channel_turns.h"

#include "policy_model.h" /* POLICY_MSG_ELEM_BYTES: which frame size channel.h's turns are for */
#include "channel.h"

static uint32_t turn_us(int layer)
{
    return layer == 0 ? CHANNEL_TURN_US_L0 : CHANNEL_TURN_US_L1;
}

uint32_t channel_window_us(int layer, unsigned n)
{
    const uint32_t need = CHANNEL_MARGIN_PERCENT * (CHANNEL_LATENCY_US + n * turn_us(layer)) / 100u;
    return need < CHANNEL_ROOM_US ? need : CHANNEL_ROOM_US;
}

/* turns in a round: as many frames' turns as fit the window after the latency, at least 1, at most n */
static uint32_t turns(int layer, unsigned n)
{
    const uint32_t w = channel_window_us(layer, n);
    uint32_t k = w > CHANNEL_LATENCY_US ? (w - CHANNEL_LATENCY_US) / turn_us(layer) : 0u;
    if (k > n) {
        k = n;
    }
    return k > 0u ? k : 1u;
}

uint32_t channel_hold_us(int layer, unsigned n, unsigned id)
{
    return (id % turns(layer, n)) * turn_us(layer);
}

uint32_t channel_layer1_round_us(unsigned n)
{
    return turns(0, n) * turn_us(0) + CHANNEL_STAGE_US;
}
