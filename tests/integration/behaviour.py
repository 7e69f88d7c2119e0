"""The behaviour record: labels, costs, statuses and node counts of every exact solver, closed loops,
dataset rows, the drive and the environment on seeded instance sets.

``python -m tests.integration.behaviour OUT.npz`` writes the record; ``test_behaviour.py`` compares the
code of today with ``tests/integration/behaviour.npz``, the record written before the package was reorganised
into layers (docs/design.md §4), so a move that changed an answer is caught.
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

import mpcq

# solvers whose answers (u, cost, label, status, nodes) are deterministic and canonical
EXACT_CASES = [
    ("paper", 1, ("exact", "alphabet-bnb", "sphere", "enumerate", "box-bnb")),
    ("paper", 2, ("exact", "alphabet-bnb", "sphere", "enumerate")),
    ("paper", 3, ("exact", "alphabet-bnb", "sphere", "enumerate", "box-bnb")),
    ("paper", 5, ("exact", "alphabet-bnb", "sphere")),
    ("paper-skewed", 3, ("exact", "sphere")),
    ("binary-neuromimetic", 2, ("exact", "enumerate", "sphere")),
    ("overcomplete-m32", 1, ("exact", "sphere")),
    ("overcomplete-m32", 2, ("exact",)),
    ("ternary16", 2, ("exact",)),
]


def tracking_scenario() -> mpcq.Scenario:
    """The README's tracking example: an on/off and a five-level channel, switching and step limits."""
    return mpcq.Scenario.from_matrices(
        Ad=[[1.0, 0.1], [0.0, 1.0]],
        Bd=[[0.0, 0.005], [0.1, 0.05]],
        h=0.1,
        C=[[1.0, 0.0]],
        Q=[[1.0]],
        P=[[5.0]],
        R=0.01 * np.eye(2),
        levels=[[0, 1], [-2, -1, 0, 1, 2]],
        S1=[0.02, 0.01],
        max_step=[1, 1],
        name="tracking-example",
    )


def _states(sc, count: int, seed: int):
    rng = np.random.default_rng(seed)
    x_ref = rng.uniform(-1, 1, (count, sc.n))
    X = x_ref + rng.normal(scale=0.1, size=(count, sc.n))
    masks = [None if i % 3 == 0 else rng.random(sc.m) < 0.75 for i in range(count)]
    return X, x_ref, masks


def _record_solutions(out: dict, key: str, solutions) -> None:
    sols = list(solutions)
    out[f"{key}/u"] = np.array([s.u for s in sols], dtype=np.int8)
    out[f"{key}/cost"] = np.array([s.cost for s in sols])
    out[f"{key}/first"] = np.array([s.first for s in sols], dtype=np.int64)
    out[f"{key}/status"] = np.array([s.status for s in sols])
    out[f"{key}/nodes"] = np.array([s.nodes for s in sols], dtype=np.int64)


def exact_solvers(out: dict) -> None:
    for name, N, solvers in EXACT_CASES:
        sc = mpcq.load_scenario(name)
        X, Xr, masks = _states(sc, 24, seed=N)
        for solver in solvers:
            mpc = mpcq.MPC(sc, N, solver=solver)
            _record_solutions(
                out,
                f"solve/{name}/N{N}/{solver}",
                (mpc.solve(X[i], Xr[i], available=masks[i]) for i in range(len(X))),
            )
        mpc = mpcq.MPC(sc, N)
        batch = mpc.solve_batch(X, Xr)
        out[f"batch/{name}/N{N}/u"] = batch.u
        out[f"batch/{name}/N{N}/cost"] = batch.cost
        out[f"batch/{name}/N{N}/status"] = batch.status.astype(str)
        out[f"batch/{name}/N{N}/nodes"] = batch.nodes
        if sc.pattern_count <= 3**8 and N <= 3:
            out[f"first_move_costs/{name}/N{N}"] = mpc.first_move_costs(X[:6], Xr[:6])


def general_solvers(out: dict) -> None:
    # npc-drive: tracking with u_prev and step limits; the README's example: levels and switching
    drive = mpcq.load_scenario("npc-drive")
    rng = np.random.default_rng(5)
    for N in (1, 2, 3):
        mpc = mpcq.MPC(drive, N)
        sols = []
        for _ in range(16):
            x = rng.normal(scale=0.5, size=drive.n)
            u_prev = rng.integers(-1, 2, drive.m)
            sols.append(mpc.solve(x, None, reference=np.zeros((N + 1, drive.p)), u_prev=u_prev))
        _record_solutions(out, f"solve/npc-drive/N{N}/exact", sols)
    sc = tracking_scenario()
    for solver in ("exact", "enumerate", "sphere"):
        mpc = mpcq.MPC(sc, 3, solver=solver)
        rng = np.random.default_rng(7)
        sols = []
        for _ in range(16):
            reference = rng.normal(scale=0.3, size=(4, 1))
            u_prev = [int(rng.integers(0, 2)), int(rng.integers(-2, 3))]
            sols.append(mpc.solve(rng.normal(size=2), reference=reference, u_prev=u_prev))
        _record_solutions(out, f"solve/tracking-example/N3/{solver}", sols)
    mpc = mpcq.MPC(sc, 2)
    out["first_move_costs/tracking-example/N2"] = mpc.first_move_costs(
        np.array([[0.1, 0.0], [-0.3, 0.2]]), reference=np.zeros((3, 1)), u_prev=[0, 1]
    )


def random_policy(sc, hidden: int = 16, seed: int = 0):
    """A classifier surrogate of ``sc`` with seeded random weights (a label policy, no training)."""
    from mpcq.learn.features import compute_features, default_features
    from mpcq.learn.mlp import MLPPolicy

    rng = np.random.default_rng(seed)
    features = default_features(sc)
    width = compute_features(features, sc, np.zeros((1, sc.n)), np.zeros((1, sc.n))).shape[1]
    K = len(sc.alphabet())
    layers = [
        (rng.normal(size=(hidden, width)), rng.normal(size=hidden)),
        (rng.normal(size=(K, hidden)), rng.normal(size=K)),
    ]
    meta = {"kind": "mpcq-surrogate", "horizon": 3, "architecture": {"hidden": [hidden]}}
    meta["features"] = features
    return MLPPolicy(sc, layers, np.zeros(width), np.ones(width), features, meta)


def _record_trajectory(out: dict, key: str, traj) -> None:
    out[f"{key}/x_qs"] = traj.x_qs
    if traj.x_ref is not None:
        out[f"{key}/x_ref"] = traj.x_ref
    out[f"{key}/labels"] = traj.labels
    out[f"{key}/patterns"] = traj.patterns
    out[f"{key}/status"] = np.array(traj.status)


def closed_loops(out: dict) -> None:
    paper = mpcq.load_scenario("paper")
    for dropout in (0, 1):
        traj = mpcq.simulate(paper, mpcq.MPC(paper, 3), [0.8, -0.3], 40, dropout=dropout, seed=3)
        _record_trajectory(out, f"simulate/paper/N3/dropout{dropout}", traj)
    binary = mpcq.load_scenario("binary-neuromimetic")
    traj = mpcq.simulate(binary, mpcq.MPC(binary, 2), [0.5, 0.5], 30, dropout=1, seed=1)
    _record_trajectory(out, "simulate/binary-neuromimetic/N2", traj)
    sc = tracking_scenario()
    ref = 0.2 * np.sin(0.05 * np.arange(45))[:, None]
    traj = mpcq.simulate(sc, mpcq.MPC(sc, 3), [0.0, 0.0], 40, reference=ref)
    _record_trajectory(out, "simulate/tracking-example/N3", traj)
    # label policies (not an MPC): a seeded random network, and it mapped onto paper-rotated (Lemma 1)
    net = random_policy(paper)
    traj = mpcq.simulate(paper, net, [0.3, 0.7], 30, dropout=1, seed=2)
    _record_trajectory(out, "simulate/paper/network", traj)
    mapped = mpcq.transfer.map_policy(net, [[0.0, 1.0], [-1.0, 0.0]], "paper-rotated")
    traj = mpcq.simulate("paper-rotated", mapped, [0.0, 1.0], 30, dropout=1, seed=2)
    _record_trajectory(out, "simulate/paper-rotated/mapped", traj)


def datasets(out: dict) -> None:
    import mpcq.data as ds

    cases = {
        "paper": ds.GenerationConfig(n=200, steps=20, dropout=1, seed=4),
        "paper-test": ds.GenerationConfig(split="test", n=120, steps=10),
        "npc-drive": ds.GenerationConfig(scenario="npc-drive", horizon=2, n=120, steps=30, seed=1),
        "binary-neuromimetic": ds.GenerationConfig(
            scenario="binary-neuromimetic", horizon=2, n=100, steps=25
        ),
    }
    for name, config in cases.items():
        table, _ = ds.generate_chunk(config, 0)
        for column in ("x_qs", "pattern", "u_prev", "mask"):
            if column in table.column_names:
                out[f"dataset/{name}/{column}"] = ds.vectors(table, column)
        for column in ("label", "prev_label", "cost", "nodes", "trajectory", "step"):
            out[f"dataset/{name}/{column}"] = table.column(column).to_numpy()
        out[f"dataset/{name}/status"] = np.array(table.column("status").to_pylist())


def drive(out: dict) -> None:
    from mpcq.evaluate.drives import simulate_drive

    result = simulate_drive(2, periods=1, settle_periods=0)
    out["drive/N2/X"] = result.X
    out["drive/N2/U"] = result.U
    out["drive/N2/status"] = np.array(result.statuses)


def environment(out: dict) -> None:
    import mpcq.learn.rl  # noqa: F401  (registers the environment)
    from mpcq.learn.rl.env import EmulationEnv

    for name, dropout in (("paper", 1), ("binary-neuromimetic", 0)):
        env = EmulationEnv(name, max_steps=40, dropout=dropout)
        obs, info = env.reset(seed=11)
        rng = np.random.default_rng(11)
        observations, rewards, masks = [obs], [], [info["action_mask"]]
        for _ in range(40):
            action = int(rng.integers(env.action_space.n))
            obs, reward, terminated, truncated, info = env.step(action)
            observations.append(obs)
            rewards.append(reward)
            masks.append(info["action_mask"])
            if terminated or truncated:
                break
        out[f"env/{name}/obs"] = np.array(observations)
        out[f"env/{name}/reward"] = np.array(rewards)
        out[f"env/{name}/mask"] = np.array(masks)


def pattern_loop(out: dict) -> None:
    sc = mpcq.load_scenario("overcomplete-m32")
    x0 = np.array([0.5, -0.5, 0.5, 0.0])
    traj = mpcq.simulate(sc, mpcq.MPC(sc, 1), x0, 12)
    out["pattern_loop/overcomplete-m32/x_qs"] = traj.x_qs
    out["pattern_loop/overcomplete-m32/patterns"] = traj.patterns


SECTIONS = (exact_solvers, general_solvers, closed_loops, datasets, drive, environment, pattern_loop)


def record() -> dict:
    """Every section's arrays, keyed ``section/case/field``."""
    out: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for section in SECTIONS:
            section(out)
    return out


if __name__ == "__main__":
    np.savez_compressed(sys.argv[1], **record())
