"""Boards against the trainer's batched actor, tick by tick, in a form no CPU's kernels change.

    from batched_reference import follow_batched
    worst = follow_batched(model, shape, actions, after, switch=(at, new_shape))

Comparing whole closed-loop trajectories in float32 made the bound depend on the CPU: each side's
rounding feeds back through the world, and which GEMM/reduction kernels the CPU's torch picks (its
summation order) decided the position error at tick 100 (issue 26: 1.7e-7 on one CPU, 1.9e-6 on
an AMD EPYC with AVX2 and no AVX-512, against a 1e-6 bound).  Here nothing compounds through the
world and the reference does not round where it sums:

  world   a batched World stepped with the boards' own actions (teacher forcing) lands on the
          run's positions bit for bit: the same float64 code on the same inputs in one process.
  policy  at every tick the batched actor, features and weights in float64, on that same world
          state, against the board's action.  float64 rounding (1e-16 a step, 1e-13 after the GRU has
          carried 100 ticks of it) is far below the bound, in whatever order its kernels sum.

What remains is the board's own float32: its C observation builder (firmware/core, built with
-ffp-contract=off and no -march or fast-math: the same bits on every x86-64) and the actor's
stages in torch float32 with a batch of one.  Each tick adds a fresh rounding error of a few ulps
of the features (u = 2^-24 relative, on features of size O(1)); the GRU carries its state from
tick to tick with a Jacobian near 1 (it integrates), so what it carries grows linearly with the
tick and the board's action error at tick t is at most (t + 1) x E.  E, the ulps of action added
per tick, measured as max_t |da_t| / (t + 1) on an AMD EPYC (AVX2, no AVX-512), with torch's AVX2
kernels / with ATEN_CPU_CAPABILITY=default (n10 reference weights):
  circular, 100 ticks (test_runtime)                      10.0 u / 10.3 u
  circular switched to triangular at 60 (test_shape)       9.3 u /  9.2 u
  hexagonal over the faulty radios, 30 ticks (test_radio_chain): loss+latency 20.8 u / 13.8 u,
  jitter+loss 6.6 u / 6.9 u, phase+loss 6.2 u / 4.4 u
The smooth part hardly moves with the kernels because the C features' rounding dominates it, and
no torch kernel touches those; the largest (loss+latency, tick 25) is one tick's spike, where a
feature near a kink amplifies that tick's rounding, and the kernels move it by half.
ACTION_ULPS_PER_TICK = 64 is three times the largest: at tick 0 the bound is 3.8e-6, at tick 29
1.1e-4, at tick 99 3.8e-4.

A real bug moves an action far more, from its first tick (measured on the same trajectory, over
100 ticks: min / median): every edge's d_des off by 1 mm 2e-4 / 2.7e-3, one neighbour dropped
4.5e-4 / 1.1e-2, the observation one tick stale 4.6e-2 / 0.23, the GRU state lost 0.84 (median);
a bug that persists is caught at its first ticks, where the bound is 4e-6 to 4e-5.
"""

from __future__ import annotations

import numpy as np

U32 = 2.0**-24  # float32 unit roundoff
ACTION_ULPS_PER_TICK = 64


def record_steps(server) -> tuple[list, list]:
    """(actions, after): filled as `server` steps, with the actions the world applies each tick and
    the positions it lands on (the teacher forcing `follow_batched` replays)."""
    actions, after, step = [], [], server.step

    def recorded(act):
        actions.append(np.array(act, dtype=np.float64))
        onsets = step(act)
        after.append(server.positions().copy())
        return onsets

    server.step = recorded
    return actions, after


def action_bound(tick: int) -> float:
    """The most a float32 board's action may differ from the float64 batched actor's at `tick`."""
    return (tick + 1) * ACTION_ULPS_PER_TICK * U32


def follow_batched(model, shape, actions, after, switch=None, radio=None, seed: int = 0) -> float:
    """Step a batched World of `shape` (episode 0 of `seed`) with the boards' `actions` (one (N, 2)
    array a tick), told to hold switch[1] from tick switch[0] (the command into robot 0 lead_for(N)
    ticks ahead, as the boards' run; the batched flood carries it); at every tick assert that the float64
    batched actor's action on that state is within action_bound(tick) of the boards' and that the
    world then lands on after[t] (the run's positions after tick t) bit for bit.  `radio`: the
    batched radio (hil_sim.radio) the boards' run had, whose copies and ages the actor then uses
    (trainer.held_copies, as ActorPolicy); None: every message fresh, as on a lossless radio.  Returns
    the largest action difference measured in units of action_bound(tick)."""
    import torch

    from swarmform.hil_sim.switching import lead_for
    from swarmform.hil_sim.world import World
    from swarmform.trainer.checkpoint import load_model
    from swarmform.trainer.held_copies import MessageHistory
    from swarmform.trainer.observe import body_velocity, observe

    actor, _ = load_model(model)
    actor = actor.double().eval()
    n = shape.n
    w = World(n, radio=radio)  # float64
    w.reset(shape, seed=seed, episodes=1)
    history = None if radio is None else MessageHistory(1, n, actor.hidden, dtype=torch.float64)
    h = actor.initial_state(1, n).double()
    worst = 0.0
    with torch.no_grad():
        for t, (got, pos) in enumerate(zip(actions, after, strict=True)):
            if switch is not None and t == max(0, switch[0] - lead_for(n)):  # as runtime/switching.py
                w.command_shape(switch[1], at=switch[0])
            obs = observe(w, dtype=torch.float64, history=history)
            mu, h = actor(obs.node, obs.edge, obs.mask, h, obs.copies)
            if history is not None:
                history.push(obs.copies, body_velocity(w))
            err = float(np.abs(np.asarray(got) - torch.tanh(mu)[0].numpy()).max())
            assert err <= action_bound(t), (t, err, action_bound(t))
            worst = max(worst, err / action_bound(t))
            w.step(torch.as_tensor(np.asarray(got, dtype=np.float64))[None])
            assert np.array_equal(w.positions()[0], np.asarray(pos)), t
    assert len(actions) > 0
    return worst
