/*
 * handshake.h - the slot handshake on one board: who takes which point, decided by the boards alone.
 *
 * BENCHMARK.md gives robot i the slot rho_i = rank of z_i[0] among the team's codes (ties by robot
 * id).  A board knows its own code and id (EPISODE), the team size, and nothing of the others: it
 * floods the codes it knows over its radio, in HANDSHAKE frames, until it knows them all.
 *
 *   table  (id, z0) for every robot it has heard of, itself first; sent as chunks of ids
 *          first .. first + PROTO_HANDSHAKE_CHUNK - 1 (only chunks holding a known id), each chunk
 *          one radio frame (a whole wire frame fits one ESP-NOW frame at any team size), each
 *          carrying the sender's round, its claim (PROTO_NO_CLAIM: none) and whether it is done.
 *   neighbours  the robots it has heard this handshake (no one tells it who is in range).
 *   a send  every chunk of the table, one after another (board_poll emits what fits; call it
 *          until it has nothing more).
 *   rounds  the first send at the board's first poll after EPISODE (round 0).  The next round
 *          (round + 1, another send) starts at a poll where every neighbour has been heard since
 *          this board's last send, done or at this round or later (it has nothing newer to learn
 *          from them) - it has heard at least one - or HANDSHAKE_ROUND_MS after the last send, or
 *          as soon as it knows every code.  So a board sends at most once per neighbour's send: no
 *          round can follow another without a frame heard in between.
 *   claim  at a send, a board that knows all N codes claims the rank of its own among them, sends
 *          marked done, and is finished: the claim is final.  A board at round >= 2N + 2 still
 *          short of codes claims its rank among those it knows (provisional: the team may be short
 *          of a robot, and a robot that never claims never moves) and claims again at every
 *          later send, until its table is complete; each change of a claim is a revision.
 *   answers  a finished board that hears a neighbour not done answers with its table at its next
 *          poll (the neighbour then knows everything); while a neighbour heard not done has not
 *          been heard done since, it sends its table again every HANDSHAKE_ROUND_MS, at most
 *          2N + 2 times (the neighbour's own done send may have been the one lost).
 *   conflicts  a chunk that carries this board's own (provisional) claim from another robot is a
 *          conflict detected, counted; the codes that come repair it (the claim is ranked again
 *          at every send).
 *
 * Information travels one hop a round, so on a connected team every board is done within the
 * graph's diameter + 1 rounds, without loss without any timeout; two complete tables never give
 * one slot twice ((z0, id) are distinct).  Frames are taken whenever they come (late, twice, out
 * of order: merging is a set union); a chunk is refused whole, answered ERROR and counted, when it
 * names this board's own id (CONFLICT: two robots with one id), is of another team size (RANGE),
 * or contradicts the board's table (another code for an id it knows, a code that is not a finite
 * number: TABLE; the decoder refuses one that contradicts itself).
 *
 * The operator's "go" (the first SENSE) ends the handshake: the board starts its episode with its
 * claim, final or provisional (with none yet, its rank among the codes it knows).  Everything is
 * in the caller's handshake_t (no static state, no malloc): 1,672 B at PROTO_TEAM_MAX, kept by
 * board.h in the same bytes as the message cache, which is empty until the first tick.
 * trainer/handshake.py is the batched twin (E episodes at once), held equal to this file by
 * tests/test_handshake.py on the same radio draws.
 */
#ifndef HANDSHAKE_H
#define HANDSHAKE_H

#include <stdint.h>

#include "protocol.h"

#define HANDSHAKE_ROUND_MS PROTO_HANDSHAKE_ROUND_MS /* spec/protocol.py: the twin's too */
#ifndef HANDSHAKE_TEAM_MAX
#define HANDSHAKE_TEAM_MAX PROTO_TEAM_MAX /* the largest team this board can claim in; -D overrides */
#endif
#define HANDSHAKE_BITS ((HANDSHAKE_TEAM_MAX + 7) / 8)
#define HANDSHAKE_NO_SEND 0xFFu /* handshake_t.sending: no send under way */

typedef struct {
    float z0[HANDSHAKE_TEAM_MAX];           /* the code of each id known */
    uint16_t round_of[HANDSHAKE_TEAM_MAX];  /* the newest round heard from each neighbour */
    uint8_t known[HANDSHAKE_BITS];      /* ids whose code this board holds */
    uint8_t nbr[HANDSHAKE_BITS];        /* robots heard this handshake */
    uint8_t fresh[HANDSHAKE_BITS];      /* heard since this board's last send */
    uint8_t done[HANDSHAKE_BITS];       /* heard done */
    uint8_t owed[HANDSHAKE_BITS];       /* heard not done, and not heard done since (finished board) */
    uint32_t deadline_ms;               /* the round's (or the next answer's) timeout */
    uint16_t round;
    uint16_t answers;   /* timed answers sent (at most 2N + 2) */
    uint16_t conflicts; /* chunks that carried this board's own claim from another robot */
    uint16_t revisions; /* times the claim changed once made */
    uint16_t sends;     /* sends begun (each all the table's chunks) */
    uint8_t n, id;
    uint8_t claim;      /* PROTO_NO_CLAIM: none yet */
    uint8_t started;    /* round 0 sent */
    uint8_t finished;   /* table complete, claim final */
    uint8_t owe;        /* a neighbour not done was heard: answer at the next poll */
    uint8_t sending;    /* a send under way: the next chunk to look at */
    uint8_t provisional; /* a claim was made on a table short of codes */
    uint8_t send_flags, send_claim;
    uint16_t send_round;
} handshake_t;

/* What a host reads of a board's handshake (board.h keeps it from the go on). */
typedef struct {
    uint16_t round, conflicts, revisions, sends;
    uint8_t claim;       /* the slot the episode started with (PROTO_NO_CLAIM before the go) */
    uint8_t finished;    /* the claim was final */
    uint8_t provisional; /* a provisional claim was made */
} handshake_report_t;

typedef enum { HANDSHAKE_TAKEN, HANDSHAKE_OWN_ID, HANDSHAKE_BAD_TEAM, HANDSHAKE_BAD_TABLE } handshake_take_t;

void handshake_start(handshake_t *h, uint8_t team_size, uint8_t id, float z0);

/* A decoded HANDSHAKE chunk heard: merged, or refused whole (the reason). */
handshake_take_t handshake_take(handshake_t *h, const proto_handshake_t *m);

/* At time now_ms: 1 and the next chunk to broadcast in *out, or 0 when there is none now.  Call
 * again until it gives 0: a send is every chunk of the table. */
int handshake_poll(handshake_t *h, uint32_t now_ms, proto_handshake_t *out);

/* The slot this board starts its episode with at the go: its claim, or with none yet its rank
 * among the codes it knows. */
uint8_t handshake_slot(const handshake_t *h);

void handshake_report(const handshake_t *h, handshake_report_t *out);

#endif /* HANDSHAKE_H */
