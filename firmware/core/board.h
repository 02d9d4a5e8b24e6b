/*
 * board.h - one board's control tick as a state machine over protocol frames.
 *
 *   NO_EPISODE --EPISODE with PROTO_EPISODE_HANDSHAKE--> HANDSHAKE --SENSE (the go)--> as below
 *   NO_EPISODE --EPISODE--> WAIT_SENSE --SENSE--> (label, node features, stage a, send m0) WAIT_M0
 *   WAIT_M0 --every kept neighbour's fresh m0, or the deadline--> (edges, stage b, send m1) WAIT_M1
 *   WAIT_M1 --every used neighbour's fresh m1, or the deadline--> (stage c, send ACTION) WAIT_SENSE
 *
 * The tick label is a Lamport clock, so a swarm whose boards sense at slightly different times
 * still agrees on what "this tick" means: on SENSE, label = the SENSE tick, raised to the previous
 * label + 1 (if this board already ticked this episode) and to the highest sender tick stored since
 * EPISODE.  In lockstep (the world sends every SENSE tick) it is exactly the SENSE tick.  b->tick
 * is the label; own messages and the ACTION carry it.
 *
 * After stage c, with the EPISODE's PROTO_EPISODE_SAFETY flag, the safety layer (safety.h) filters
 * the action against this tick's SENSE before it goes out; the filtered one is the ACTION, and the
 * prev_action the next tick's features and odometry read.
 *
 * The odometry: in lockstep (the world waits for every ACTION) the last ACTION held the whole
 * period, one world step.  With the EPISODE's PROTO_EPISODE_FREE flag the board runs in the world's
 * time: its ACTION applies from the moment it goes out, so over the period from the last SENSE (at
 * sense_ms) to this one the motors held the ACTION before it until action_ms, and the last one
 * after.  The odometry counts w as those two blended by the time each held, over the period's
 * length, all read on the board's own clock (now_ms).  A layer that waited out its deadline delays
 * the ACTION by up to two layer timeouts, and counting the new turn for the whole period turned
 * the placement by what the robot never turned; a phase-locked team's period runs a few percent
 * long (each board hears its neighbours a radio latency late and waits for them).
 *
 * The slot handshake (handshake.h): with the EPISODE's PROTO_EPISODE_HANDSHAKE flag the board
 * claims its slot itself.  It takes the shape's points from SHAPE frames of epoch 0 (the
 * operator's, from its host or console), floods its code table in HANDSHAKE frames from its polls
 * and merges the neighbours' as they come, and the go starts the episode with its claim: the
 * placement starts at that slot and its point.  The go is the first SENSE (the operator's), or a
 * neighbour's message that comes first (that robot has had its go: its SENSE came sooner, as on
 * free-running clocks), which is then cached as any.  A SENSE before the shape is whole is refused
 * (ORDER, field n_pts of SHAPE), and a neighbour message then ignored: a board must not drive to a
 * point it does not have.  HANDSHAKE frames after the go, or before any EPISODE (a faster
 * neighbour's), are ignored, counted in `ignored`.  Without the flag
 * the EPISODE's id is the slot and q its point, and the board ticks at once.
 *
 * Before stage a, the placement (placement.h) takes this SENSE and the cached layer-0 copies: it moves the
 * board's estimate of where the shape sits, runs the slot-swap handshake and gives the target the
 * node features take; the layer-0 message carries the slot held, its point, the estimate and the
 * proposal.
 *
 * Neighbour messages go into a cache, not into the running tick: per sender, the latest layer-0
 * message (sender tick, m0, z, v_body, slot) and the latest layer-1 message (sender tick, m1).  A
 * NEIGHBOUR_MSG is taken in every phase but NO_EPISODE and never answered ORDER: a radio or serial
 * link delivers late, early, twice and out of order, and each of those is an ordinary event.  It
 * replaces the cached message of its layer when there is none, when its sender tick is greater,
 * or when the cached one expired (label - its tick > POLICY_A_MAX: a sender that restarted counts
 * again); otherwise (a repeat, an older message overtaken on the way, or own id) it is ignored
 * and counted in `ignored`.  A message carrying this board's own id comes from another robot that
 * claims the same slot (a board never hears itself): the first of an episode is answered with
 * ERROR CONFLICT, so the host learns of the duplicate; nothing on the board repairs it.  Senders this board does not keep this tick are cached too (they may be
 * kept next tick); a new sender in a full cache evicts, among the senders not kept at the last
 * SENSE, the entry whose newest message is oldest (ties: the lowest sender id), so a kept
 * neighbour's messages are never evicted.  EPISODE empties the cache and resets the label.
 *
 * Using the cache at label t: a kept neighbour is in layer 0 (mask 1) iff it has a layer-0
 * message at most POLICY_A_MAX ticks old (age = t - sender tick, 0 for a sender whose clock runs
 * ahead) from a slot in the team; its edge row is built from that message and carries its age
 * (msg_age).  In layer 1 (stage c) iff it is in layer 0 and has a layer-1 message at most
 * POLICY_A_MAX old; stage c's edges are stage b's with msg_age set to that message's age.  A layer
 * waits until every neighbour it uses has a message of sender tick >= t (layer 1 with nobody in
 * layer 0 waits for nothing), or until the deadline: a neighbour that missed it is used with its
 * older cached message, or dropped if that is too old or absent; never waited on longer.  Robot ids
 * are the slots robots start the episode with (the EPISODE's slot): a SENSE id and a message's
 * sender name the same robots, whatever slots they trade later.  Bad frames (a
 * message that does not decode or is not this model's, even a repeat; a SENSE while a tick runs;
 * anything but EPISODE or HELLO before an episode) are answered with an ERROR frame and counted,
 * never acted on.  A HELLO received (any field values) is answered with this board's HELLO, in any
 * phase.
 *
 * Everything lives in the caller's board_t (no static state, no malloc); the output of each call
 * is wire bytes (COBS frames, 0x00-delimited) written to the caller's buffer.
 *
 * RAM, measured for the RP2040 (n10 int8 export, K_MAX 16, hidden 32; arm-none-eabi-gcc
 * -mcpu=cortex-m0plus -mthumb -O2, a probe file of `char x[sizeof(board_t)]` arrays read with
 * arm-none-eabi-nm -S; firmware/README.md has the command): sizeof(board_t) = 10,844 B under
 * protocol v5, of which the cache is 4,960 B (BOARD_CACHE 20 x 248 B an entry, the placement's
 * copies of the last two layer-0 messages included) and shares its bytes with the slot handshake's
 * table (handshake_t, 1,712 B at TEAM_MAX), the placement 1,196 B (placement.h) and the incoming
 * shape 2,052 B (shape.h); 13,072 B under v4, before the edge rows were built a row at a time (the
 * float table of 1,280 B is gone), the handshake came to the board, and the stages read the cache
 * through row pointers (the 1,024 B gathered copy is gone).  The Pico SDK app (`swarmform firmware
 * build --target pico --link uart --core 0`) holds 16,240 B of static RAM with the UART ring
 * (4,096 B): within the 16 KB budget, by 144 B.
 */
#ifndef BOARD_H
#define BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "handshake.h"
#include "placement.h"
#include "obs.h"
#include "policy.h"
#include "protocol.h"
#include "safety.h"
#include "shape.h"

#define BOARD_FW_VERSION 0x000100UL /* 0.1.0: major << 16 | minor << 8 | patch */
/* the most wire bytes one call can emit: a SHAPE relay, m0, m1 and ACTION (no neighbours; board.c
 * checks the four fit), or one ERROR */
#define BOARD_OUT_MAX (3 * PROTO_WIRE_MAX)

/* Cache entries: one per sender heard recently.  K_MAX + 4: the K_MAX kept neighbours are never
 * evicted, and 4 more hold senders about to be kept (a robot crossing into the nearest K_MAX) and
 * early messages.  Teams of up to BOARD_CACHE + 1 robots never evict at all, which is where the
 * batched model (hil_sim.radio, no eviction) equals a board exactly; in a crowd of more, a sender
 * that becomes kept may have had its last message evicted and counts as silent for that tick.
 * -DBOARD_CACHE overrides it (> POLICY_K_MAX). */
#ifndef BOARD_CACHE
#define BOARD_CACHE (POLICY_K_MAX + 4)
#endif

typedef enum { BOARD_NO_EPISODE, BOARD_WAIT_SENSE, BOARD_WAIT_M0, BOARD_WAIT_M1, BOARD_HANDSHAKE } board_phase_t;

/* One sender's latest message of each layer (have bit l: layer l cached; have 0: a free entry). */
typedef struct {
    uint32_t tick[2]; /* the sender's tick of the layer-0 / layer-1 message */
    obs_msg0_t msg0;  /* z, v_body, slot, q of the layer-0 message */
    /* what the placement reads of the newest two layer-0 messages ([0] the newest): at a SENSE it takes
     * the newest one sent before this tick, so a neighbour whose message of this tick came in
     * early still counts with its last tick's (placement.h) */
    placement_copy_t fc[2];
    policy_msg_t m[2][POLICY_HIDDEN];
    uint8_t sender;
    uint8_t have;
} board_entry_t;

typedef struct {
    board_phase_t phase;
    uint32_t board_id;
    uint32_t layer_timeout_ms; /* how long one layer waits for neighbours */
    uint32_t deadline_ms;
    uint32_t errors;  /* ERROR frames sent */
    uint32_t ignored;   /* messages not cached: repeated, older than the cached one, or own */
    uint32_t tick;      /* this tick's label */
    uint32_t heard_max; /* highest sender tick cached since EPISODE */
    uint32_t filtered;  /* ACTIONs the safety layer changed this episode (safety.h) */
    uint8_t ticked;     /* a SENSE ran this episode: the label moves on from tick */
    uint8_t conflict;   /* ERROR CONFLICT sent this episode (a message carried own id) */
    handshake_report_t report; /* how this episode's handshake went (at the go; handshake.h) */
    proto_episode_t episode;
    placement_t placement; /* the shape's placement and the slot held (placement.h) */
    shape_t shape; /* the next shape, on its way (shape.h) */
    float vel_body[2];
    float prev_action[2];
    float before_action[2]; /* the ACTION before prev_action (the free odometry's blend) */
    uint32_t sense_ms;      /* when this tick's SENSE came in, board time */
    uint32_t action_ms;     /* when the last ACTION went out, board time */
    obs_nbr_t nbr[PROTO_SENSE_MAX_COUNT];
    int n_nbr; /* neighbours the last SENSE listed (the safety layer reads them all) */
    uint8_t keep[POLICY_K_MAX];
    int k;
    uint8_t mask[POLICY_K_MAX]; /* stage b: kept, a usable m0 cached, sender in the team */
    policy_feat_t node[POLICY_NODE_DIM];
    policy_edge_t edge[POLICY_K_MAX * POLICY_EDGE_DIM];
    policy_msg_t m0_own[POLICY_MSG0_LEN], m1_own[POLICY_MSG1_LEN];
    /* the running stage's neighbour messages: row r points at kept neighbour r's cached m0 (stage
     * b), then m1 (stage c); read only where masked.  Pointers, not a gathered copy: 64 B, not
     * K_MAX x H messages (1,024 B at int8).  The cache does not change during a stage call. */
    const policy_msg_t *m_nbr[POLICY_K_MAX];
    union { /* the handshake ends at the first tick, before the cache holds anything */
        board_entry_t cache[BOARD_CACHE];
        handshake_t handshake;
    } mem;
    policy_state_t h[POLICY_HIDDEN];
    policy_work_t work;
} board_t;

void board_init(board_t *b, uint32_t board_id, uint32_t layer_timeout_ms);

/* The HELLO frame (board id, firmware version, model hash, contract version) as wire bytes. */
size_t board_hello(const board_t *b, uint8_t *out, size_t cap);

/* One received frame (its COBS bytes, delimiter optional) at time now_ms; returns the bytes
 * written to out (cap >= BOARD_OUT_MAX). */
size_t board_on_frame(board_t *b, const uint8_t *wire, size_t len, uint32_t now_ms, uint8_t *out,
                      size_t cap);

/* An ERROR frame (code, about = frame type or 0, field or PROTO_NO_FIELD) for something the port
 * rejected itself (a frame dropped by proto_rx_push for its size), counted like the board's own. */
size_t board_reject(board_t *b, int code, int about, unsigned field, uint8_t *out, size_t cap);

/* How long a port may wait for input before it must call board_poll (at most `most` ms). */
uint32_t board_wait_ms(const board_t *b, uint32_t now_ms, uint32_t most);

/* Call often: past the deadline, a waiting layer goes on with what the cache holds; during the
 * handshake, its sends (call until it writes nothing: a table of many chunks may not fit one out). */
size_t board_poll(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap);

#endif /* BOARD_H */
