"""Throughput of sydebo's batched dynamics against Pinocchio, measured in one run on one machine.

    python benchmarks/bench_dynamics.py [--batches 1 64 1024 8192] [--rounds 3] [--threads 1]
                                        [--alternatives] [--device cpu]

For each batch size B it times, per state: ``forward_dynamics`` against ``pinocchio.aba`` called
in a Python loop, and ``rk4_jacobians`` (exact, and ``stages="first"``) against the Pinocchio RK4
chain -- ``computeABADerivatives`` at the four RK4 stages composed with numpy, per state, in a
Python loop. Ratios > 1 mean sydebo has the higher throughput. On a shared machine the load
changes from second to second, so each round times Pinocchio and then sydebo, and the table
gives medians over the rounds (ratios of medians), with the range of the forward-dynamics times.

Pinocchio's speed depends on its release: the oracle pinned for the tests (4.0.0) is slower than
4.1.0, whose per-call times measured on this project's 2-core machine are the targets' anchor
(aba 2.2 us, 2.3x faster than 4.0.0's; computeABADerivatives 4.7 us). The "vs 4.1" columns rescale
the Pinocchio times measured in the same run to 4.1.0 (aba: divided by 2.3, so that the ratio
follows the machine's load as both codes do; the chain: 4.0.0's derivative time replaced by the
anchor's), so a run against 4.0.0 still shows the ratio the targets mean.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pinocchio
import torch

from sydebo import dynamics
from sydebo.robot import load_robot

ANCHOR_ABA_US = 2.2
ABA_4_0_OVER_4_1 = 2.3  # pinocchio 4.0.0's aba time over 4.1.0's on this machine (5.1 us / 2.2 us)
ANCHOR_ABA_DERIVATIVES_US = 4.7


def best_time(fn, repeats: int, min_seconds: float = 0.3) -> float:
    """Median of repeated wall times (s), after one warm-up call; repeats until min_seconds spent."""
    fn()
    times = []
    start = time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if len(times) >= 50 * repeats:
            break
    return statistics.median(times)


def pinocchio_rk4_chain(model, data, x, u, dt):
    n = model.nq
    eye, zero, eye2 = np.eye(n), np.zeros((n, n)), np.eye(2 * n)

    def stage(xs):
        pinocchio.computeABADerivatives(model, data, xs[:n], xs[n:], u)
        minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
        return (np.concatenate([xs[n:], data.ddq]), np.block([[zero, eye], [data.ddq_dq, data.ddq_dv]]),
                np.vstack([zero, minv]))

    k1, a1, b1 = stage(x)
    k2, a2, b2 = stage(x + 0.5 * dt * k1)
    k3, a3, b3 = stage(x + 0.5 * dt * k2)
    _, a4, b4 = stage(x + dt * k3)
    dx2, du2 = a2 @ (eye2 + 0.5 * dt * a1), b2 + 0.5 * dt * a2 @ b1
    dx3, du3 = a3 @ (eye2 + 0.5 * dt * dx2), b3 + 0.5 * dt * a3 @ du2
    dx4, du4 = a4 @ (eye2 + dt * dx3), b4 + dt * a4 @ du3
    return eye2 + dt / 6 * (a1 + 2 * dx2 + 2 * dx3 + dx4), dt / 6 * (b1 + 2 * du2 + 2 * du3 + du4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 8192])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (Pinocchio, then sydebo)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--alternatives", action="store_true", help="also time autograd and finite differences")
    parser.add_argument("--pin-states", type=int, default=2000, help="states in the Pinocchio loops")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    robot = load_robot(device=args.device)
    model = pinocchio.buildModelFromUrdf(robot.urdf_path)
    data = model.createData()
    generator = np.random.default_rng(0)
    n, dt = robot.nq, 0.01
    q_max = robot.planning_limits.q_max.cpu().numpy()

    states = args.pin_states
    qs = generator.uniform(-q_max, q_max, (states, n))
    vs = generator.normal(0, 1, (states, n))
    ts = generator.normal(0, 10, (states, n))
    chain_states = max(states // 4, 100)
    xs = np.concatenate([qs, vs], 1)

    def per_state(loop, count):
        t0 = time.perf_counter()
        for k in range(count):
            loop(k)
        return (time.perf_counter() - t0) / count

    def time_pinocchio():
        return (per_state(lambda k: pinocchio.aba(model, data, qs[k], vs[k], ts[k]), states),
                per_state(lambda k: pinocchio.computeABADerivatives(model, data, qs[k], vs[k], ts[k]), states),
                per_state(lambda k: pinocchio_rk4_chain(model, data, xs[k], ts[k], dt), chain_states))

    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    inputs = {}
    for batch in args.batches:
        gen = torch.Generator().manual_seed(batch)
        q = ((2 * torch.rand(batch, n, generator=gen, dtype=torch.float64) - 1) * robot.planning_limits.q_max.cpu()).to(args.device)
        qd = torch.randn(batch, n, generator=gen, dtype=torch.float64).to(args.device)
        tau = (10 * torch.randn(batch, n, generator=gen, dtype=torch.float64)).to(args.device)
        inputs[batch] = (q, qd, tau, torch.cat([q, qd], -1))

    def time_sydebo(batch):
        q, qd, tau, x = inputs[batch]
        repeats = 20 if batch <= 64 else 5

        def timed(fn):
            return best_time(lambda: (fn(), sync()), repeats) / batch

        return (timed(lambda: dynamics.forward_dynamics(robot, q, qd, tau)),
                timed(lambda: dynamics.rk4_jacobians(robot, x, tau, dt)),
                timed(lambda: dynamics.rk4_jacobians(robot, x, tau, dt, stages="first")))

    pin_rounds, ours_rounds = [], {batch: [] for batch in args.batches}
    for _ in range(args.rounds):
        pin_rounds.append(time_pinocchio())
        for batch in args.batches:
            ours_rounds[batch].append(time_sydebo(batch))
    pin_aba, pin_derivatives, pin_chain = (statistics.median(r[j] for r in pin_rounds) for j in range(3))
    # Rescale to 4.1.0: aba proportionally (the target is pin 4.0.0's time / 2.3 in the same run);
    # the chain keeps its Python overhead with 4.1.0's faster derivative calls.
    anchor_aba = pin_aba / ABA_4_0_OVER_4_1
    anchor_chain = pin_chain - 4 * (pin_derivatives - ANCHOR_ABA_DERIVATIVES_US * 1e-6)

    print(f"pinocchio {pinocchio.__version__}: aba {pin_aba * 1e6:.2f} us "
          f"[{min(r[0] for r in pin_rounds) * 1e6:.2f}-{max(r[0] for r in pin_rounds) * 1e6:.2f}], "
          f"computeABADerivatives {pin_derivatives * 1e6:.2f} us, RK4 Jacobian chain {pin_chain * 1e6:.1f} us "
          f"per state (4.1.0: aba {anchor_aba * 1e6:.2f} us, anchored at {ANCHOR_ABA_US} us unloaded; "
          f"chain {anchor_chain * 1e6:.1f} us)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}, float64, "
          f"medians of {args.rounds} interleaved rounds\n")
    header = (f"{'B':>6} | {'fwd dyn us/state':>16} {'range':>11} {'vs pin':>7} {'vs 4.1':>7} | "
              f"{'rk4 jac us/state':>16} {'vs pin':>7} {'vs 4.1':>7} | {'first-stage us':>14} {'vs pin':>7} {'vs 4.1':>7}")
    print(header)
    print("-" * len(header))
    for batch in args.batches:
        fwd, jac, first = (statistics.median(r[j] for r in ours_rounds[batch]) for j in range(3))
        low, high = min(r[0] for r in ours_rounds[batch]), max(r[0] for r in ours_rounds[batch])
        print(f"{batch:>6} | {fwd * 1e6:>16.2f} {f'{low * 1e6:.2f}-{high * 1e6:.2f}':>11} {pin_aba / fwd:>7.2f} "
              f"{anchor_aba / fwd:>7.2f} | {jac * 1e6:>16.2f} {pin_chain / jac:>7.2f} "
              f"{anchor_chain / jac:>7.2f} | {first * 1e6:>14.2f} {pin_chain / first:>7.2f} {anchor_chain / first:>7.2f}")

    if args.alternatives:
        print("\nAlternative derivative methods for rk4_jacobians, B = 64 knots:")
        batch = 64
        x = torch.randn(batch, 2 * n, dtype=torch.float64, device=args.device)
        u = torch.randn(batch, n, dtype=torch.float64, device=args.device)
        step = lambda xx, uu: dynamics.rk4_step(robot, xx, uu, dt)  # noqa: E731
        auto = torch.func.vmap(torch.func.jacrev(step, argnums=(0, 1)))
        fwd_mode = torch.func.vmap(torch.func.jacfwd(step, argnums=(0, 1)))
        eps = 1e-6

        def finite_differences():
            directions = torch.eye(3 * n, dtype=torch.float64, device=args.device) * eps
            xu = torch.cat([x, u], -1)
            plus = (xu[:, None] + directions).reshape(-1, 3 * n)
            minus = (xu[:, None] - directions).reshape(-1, 3 * n)
            both = torch.cat([plus, minus])
            out = step(both[:, : 2 * n], both[:, 2 * n :]).reshape(2, batch, 3 * n, 2 * n)
            return (out[0] - out[1]) / (2 * eps)

        for name, fn in (("analytic (exact stages)", lambda: dynamics.rk4_jacobians(robot, x, u, dt)),
                         ("analytic (first stage)", lambda: dynamics.rk4_jacobians(robot, x, u, dt, stages="first")),
                         ("vmap(jacrev(rk4_step))", lambda: auto(x, u)),
                         ("vmap(jacfwd(rk4_step))", lambda: fwd_mode(x, u)),
                         ("central differences in the batch", finite_differences)):
            print(f"  {name:<34} {best_time(fn, 3) / batch * 1e6:>10.1f} us per knot")


if __name__ == "__main__":
    main()
