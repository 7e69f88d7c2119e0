"""The learned pipeline past the alphabet (m = 20: 3^20 patterns, no labels), the certified
``guided`` mode and the training-support warning."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import mpcq
import mpcq.data as ds
from mpcq.apps.bench.timing import policy_latency
from mpcq.common.errors import MpcqInputError, OutOfSupportWarning
from mpcq.core.scenarios.overcomplete import overcomplete
from mpcq.learn.checkpoint import load_policy
from mpcq.learn.heads import ChannelPolicy, default_decode
from mpcq.learn.level_search import LevelSearchPolicy
from mpcq.learn.surrogate import TrainConfig, train_surrogate
from mpcq.loop.rollout import PlanController, PolicyController, controller_for

M = 20
SC = overcomplete(M)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """generate (a few hundred rows) -> train (a few epochs) -> save -> load."""
    root = tmp_path_factory.mktemp("scale")
    data = root / "m20.parquet"
    config = ds.GenerationConfig(n=1200, steps=20, scenario=SC.name, scenario_data=SC.to_dict())
    ds.generate(config, data, workers=1)
    # one torch thread: two spin-waiting threads on a shared 2-core machine are far slower
    policy, _ = train_surrogate(data, TrainConfig(hidden=(128, 128), epochs=30, threads=1))
    policy.save(root / "model")
    return data, load_policy(root / "model", kinds=("surrogate",))


def _dataset_states(data, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The first ``count`` rows' ``(x_qs, x_ref)`` of the pipeline's dataset."""
    table, _ = ds.load_dataset(data)
    return ds.vectors(table, "x_qs")[:count], ds.vectors(table, "x_ref")[:count]


def test_dataset_past_the_alphabet_labels_patterns(pipeline):
    data, _ = pipeline
    table, meta = ds.load_dataset(data, scenario=SC, horizon=3)
    assert table.num_rows == 1200
    assert meta["alphabet"] == {"enumerable": False, "size": None, "pattern_count": str(3**M)}
    assert (table.column("label").to_numpy() == -1).all()
    patterns = ds.vectors(table, "pattern")
    assert patterns.shape == (1200, M) and set(np.unique(patterns)) <= {-1, 0, 1}
    assert set(table.column("status").to_pylist()) == {"optimal"}
    # the pattern column is the MPC's optimal first move: re-solving a row gives its cost
    row = 7
    sol = mpcq.MPC(SC, 3).solve(ds.vectors(table, "x_qs")[row], ds.vectors(table, "x_ref")[row])
    assert sol.cost == pytest.approx(table.column("cost").to_numpy()[row], rel=1e-9)
    assert ds.info(data)["label_histogram"] == []


def test_channel_head_checkpoint_and_act_pattern(pipeline):
    data, policy = pipeline
    assert isinstance(policy, ChannelPolicy) and policy.kind == "surrogate"
    arch = policy.meta["architecture"]
    assert arch["output"] == "channels" and arch["levels"] == [-1, 0, 1] and arch["outputs"] == 3 * M
    assert policy.features == ["e", "v", "x_qs"]
    assert policy.meta["metrics"]["val_accuracy"] > 0.8  # per channel, after 30 epochs
    X, Xr = _dataset_states(data, 50)
    batch = policy.act_pattern_batch(X, Xr)
    assert batch.dtype == np.int8 and batch.shape == (50, M)
    assert np.array_equal(policy.act_pattern(X[3], Xr[3]), batch[3])
    mask = np.ones(M, bool)
    mask[:5] = False
    assert not policy.act_pattern(X[3], Xr[3], mask)[:5].any()  # dropped channels stay 0
    with pytest.raises(MpcqInputError, match="act_pattern"):
        policy.act(X[3], Xr[3])
    with pytest.raises(MpcqInputError, match="act_pattern"):
        policy.act_batch(X, Xr)
    with warnings.catch_warnings():  # latency() draws states from a box wider than the support
        warnings.simplefilter("ignore", OutOfSupportWarning)
        assert policy_latency(policy, count=200)["single_median_us"] > 0


def test_closed_loop_of_channel_policy_runs(pipeline):
    _, policy = pipeline
    x0 = np.array([0.5, -0.3, 0.2, 0.4])
    run = mpcq.simulate(SC, policy, x0, 20)
    exact = mpcq.simulate(SC, mpcq.MPC(SC, 3), x0, 20)
    assert run.patterns.shape == (20, M) and np.isfinite(run.x_qs).all()
    assert set(run.status) == {"policy"} and np.all(run.labels == -1)  # no labels past the alphabet

    class Idle:  # every channel off: the plant drifts on its own (a PatternPolicy of the protocol)
        scenario, kind, horizon, has_labels, description = SC, "surrogate", 3, False, "idle"

        def act_pattern(self, x_qs, x_ref=None, available=None, *, u_prev=None, reference=None):
            return np.zeros(M, np.int8)

    assert isinstance(Idle(), mpcq.PatternPolicy)
    idle = mpcq.simulate(SC, Idle(), x0, 20)
    # the searched decode can beat the MPC on Σ‖e‖² (the MPC also pays for its inputs): no lower bound
    assert run.tracking_cost < min(1.5 * exact.tracking_cost, 0.5 * idle.tracking_cost)


def test_search_decode_is_a_local_minimum_of_the_mpc_cost(pipeline):
    """decode="search": no single level change lowers J, and J is no higher than the heads' start."""
    data, policy = pipeline
    assert policy.decode == "search" and policy.meta["architecture"]["decode"] == "search"
    model = mpcq.MPC(SC, 3)
    X, Xr = _dataset_states(data, 6)
    mask = np.ones(M, bool)
    mask[[2, 11]] = False
    for x, xr in zip(X, Xr, strict=True):
        U = policy.act_sequence(x, xr, mask)
        assert U.shape == (3, M) and U.dtype == np.int8 and not U[0, [2, 11]].any()
        assert np.array_equal(policy.act_pattern(x, xr, mask), U[0])
        assert np.array_equal(policy.act_pattern(np.repeat(x, 2)[::2], xr, mask), U[0])  # a strided view
        J = model.cost(x, xr, U)
        assert model.model.cost(x, xr, _neighbours(U, mask, pairs=False)).min() >= J - 1e-12 * (1 + J)
        policy.decode = "argmax"
        start = np.zeros((3, M), np.int8)
        start[0] = policy.act_pattern(x, xr, mask)
        policy.decode = "search"
        assert model.cost(x, xr, start) >= J - 1e-12
    # the batch path decides as the single one
    batch = policy.act_pattern_batch(X, Xr, mask)
    assert all(np.array_equal(batch[k], policy.act_pattern(X[k], Xr[k], mask)) for k in range(6))


def _neighbours(U: np.ndarray, mask: np.ndarray, pairs: bool) -> np.ndarray:
    """Every sequence one level change from ``U`` (the first step's channels ``mask`` drops held),
    and with ``pairs`` every one two changes away in the pairs decode's neighbourhood: where the
    first variable is in use, or both are one channel."""
    N, m = U.shape
    free = [(j, i) for j in range(N) for i in range(m) if j > 0 or mask[i]]
    out = []
    for a, (j, i) in enumerate(free):
        for v in (-1, 0, 1):
            if v == U[j, i]:
                continue
            V = U.copy()
            V[j, i] = v
            out.append(V)
            for jj, ii in free[a + 1 :] if pairs else ():
                if not (U[j, i] or U[jj, ii] or ii == i):
                    continue
                for w in (-1, 0, 1):
                    if w != U[jj, ii]:
                        W = V.copy()
                        W[jj, ii] = w
                        out.append(W)
    return np.array(out)


@pytest.mark.parametrize("moves", ["pairs", "drops"])
def test_pairs_decode_is_a_pair_local_minimum_below_the_single_search(pipeline, moves):
    """decode="pairs" and "drops" (pairs, then restarts): no single change and no pair move of its
    neighbourhood lowers J, J is no higher than the single-variable search's; the no-network
    search is such a minimum too."""
    data, policy = pipeline
    model = mpcq.MPC(SC, 3)
    X, Xr = _dataset_states(data, 4)
    mask = np.ones(M, bool)
    mask[[5]] = False
    search = LevelSearchPolicy(SC, 3, moves)
    try:
        for x, xr in zip(X, Xr, strict=True):
            policy.decode = "search"
            single = model.cost(x, xr, policy.act_sequence(x, xr, mask))
            policy.decode = moves
            U = policy.act_sequence(x, xr, mask)
            assert np.array_equal(policy.act_pattern(x, xr, mask), U[0]) and not U[0, 5]
            J = model.cost(x, xr, U)
            assert single >= J - 1e-12 * (1 + J)
            assert model.model.cost(x, xr, _neighbours(U, mask, pairs=True)).min() >= J - 1e-12 * (1 + J)
        batch = policy.act_pattern_batch(X, Xr, mask)
        assert all(np.array_equal(batch[k], policy.act_pattern(X[k], Xr[k], mask)) for k in range(4))
    finally:
        policy.decode = "search"
    patterns = search.act_pattern_batch(X, Xr, mask)
    assert patterns.shape == (4, M) and patterns.dtype == np.int8 and not patterns[:, 5].any()
    assert np.array_equal(search.act_pattern(X[0], Xr[0], mask), patterns[0])
    assert search.kind == "search" and "u = 0" in search.description


def test_search_with_a_coupled_R_is_a_pair_local_minimum_of_the_mpc_cost():
    """A coupled R (its root as sparse rows of the least-squares form): the search's J is the MPC's
    cost, no neighbour of its pair neighbourhood lowers it, and the batch decides as the single."""
    sc = overcomplete(10, seed=2, coupling=0.3)
    model = mpcq.MPC(sc, 2)
    search = LevelSearchPolicy(sc, 2, "pairs")
    rng = np.random.default_rng(4)
    X, Xr = rng.normal(scale=0.5, size=(5, 4)), rng.normal(scale=0.3, size=(5, 4))
    mask = np.ones(10, bool)
    mask[3] = False
    batch = search.act_sequence_batch(X, Xr, mask)
    for k in range(5):
        U = search.act_sequence(X[k], Xr[k], mask)
        assert np.array_equal(U, batch[k]) and not U[0, 3]
        J = model.cost(X[k], Xr[k], U)
        assert model.model.cost(X[k], Xr[k], _neighbours(U, mask, pairs=True)).min() >= J - 1e-12 * (1 + J)


def test_level_search_refuses_what_it_cannot_search():
    with pytest.raises(MpcqInputError, match="unknown moves"):
        LevelSearchPolicy(SC, 3, "beam")
    switching = mpcq.Scenario.from_matrices(
        Ad=[[1.0]], Bd=[[0.1, -0.1]], h=0.1, P=[[1.0]], Q=[[1.0]], R=np.eye(2), levels=[0, 1], S1=0.1
    )
    with pytest.raises(MpcqInputError, match="standard class only"):
        LevelSearchPolicy(switching, 2)


def test_decode_setting_is_checked_and_kept_in_the_checkpoint(pipeline, tmp_path):
    from mpcq.learn.heads import checkpoint_decode

    data, policy = pipeline
    with pytest.raises(MpcqInputError, match="unknown decode"):
        policy.decode = "beam"
    with pytest.raises(MpcqInputError, match="unknown decode"):
        TrainConfig(decode="beam")
    with pytest.raises(MpcqInputError, match="head='channels'` only"):
        TrainConfig(head="classes", decode="search")
    # checkpoints written before the setting carried a description: they decode by argmax
    assert checkpoint_decode({"decode": "argmax per channel, dropped channels 0"}) == "argmax"
    assert checkpoint_decode({"decode": "drops"}) == "drops"
    assert [default_decode(N) for N in (1, 3, 4, 5)] == ["search", "search", "drops", "drops"]
    policy.decode = "argmax"
    try:
        policy.save(tmp_path / "model")
    finally:
        policy.decode = "search"
    reloaded = load_policy(tmp_path / "model")
    assert reloaded.decode == reloaded.meta["architecture"]["decode"] == "argmax"  # as it was saved
    x, xr = ds.vectors(ds.load_dataset(data)[0], "x_qs")[0], ds.vectors(ds.load_dataset(data)[0], "x_ref")[0]
    assert np.array_equal(reloaded.act_pattern(x, xr), reloaded.act_pattern_batch(x[None], xr[None])[0])


def _instances(count: int, radius: float, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        x_ref = rng.normal(size=4)
        x_ref *= radius * rng.random() / np.linalg.norm(x_ref)
        out.append((x_ref + 0.1 * rng.normal(size=4), x_ref))
    return out


def test_guided_solves_equal_exact_and_count_proposals(pipeline):
    _, policy = pipeline
    exact = mpcq.MPC(SC, 3)
    guided = mpcq.MPC(SC, 3, solver="guided", guide=policy)
    for x_qs, x_ref in _instances(25, 1.0, 3):
        a, b = exact.solve(x_qs, x_ref), guided.solve(x_qs, x_ref)
        assert a.status == b.status == "optimal"
        assert b.cost == pytest.approx(a.cost, rel=1e-9, abs=1e-12)
        # box-bnb reports J itself now: it must be the rollout's
        assert a.cost == pytest.approx(exact.cost(x_qs, x_ref, a.u), rel=1e-11, abs=1e-12)
    stats = guided._solver.stats
    assert stats["solves"] == 25 and stats["proposed"] + stats["deferred"] == 25
    assert 0 <= stats["proposal_optimal"] <= stats["proposed"]
    assert guided.method == "guided(box-bnb)"


@pytest.mark.parametrize("moves", ["pairs", "drops"])
def test_a_warm_start_seeds_the_search_and_the_closed_loop_carries_the_plan(pipeline, moves):
    """act_sequence(warm_start=W): a pair local minimum no higher than W itself (the no-network
    search) or than W with the heads' first pattern (the policy); bad warm starts are refused in one
    line. In closed loop a pairs policy runs under a PlanController that hands every search the
    previous plan shifted by one step: the run is that hand-written loop."""
    data, policy = pipeline
    model = mpcq.MPC(SC, 3)
    X, Xr = _dataset_states(data, 3)
    mask = np.ones(M, bool)
    mask[[2]] = False
    search = LevelSearchPolicy(SC, 3, moves)
    try:
        policy.decode = "argmax"
        heads = [policy.act_pattern(x, xr, mask) for x, xr in zip(X, Xr, strict=True)]
        policy.decode = moves
        for k, (x, xr) in enumerate(zip(X, Xr, strict=True)):
            W = model.solve(x, xr, available=mask).u  # a good start: the optimum itself
            W[0, 2] = 1  # made worse, and using the dropped channel the search must clear
            for searcher, start in ((search, np.where(np.arange(M) == 2, 0, W)), (policy, W.copy())):
                if searcher is policy:
                    start[0] = heads[k]
                U = searcher.act_sequence(x, xr, mask, warm_start=W)
                J = model.cost(x, xr, U)
                start_cost = model.cost(x, xr, start.astype(np.int8))
                assert not U[0, 2] and start_cost >= J - 1e-12 * (1 + J)
                assert model.model.cost(x, xr, _neighbours(U, mask, pairs=True)).min() >= J - 1e-12 * (1 + J)
        for bad, words in (
            ([[1, 0]], "shape"),
            (np.full((3, M), 2), "levels"),
            (np.full((3, M), 0.5), "levels"),
        ):
            with pytest.raises(MpcqInputError, match=f"warm_start.*{words}|{words}.*warm_start") as err:
                policy.act_sequence(X[0], Xr[0], warm_start=bad)
            assert "\n" not in str(err.value)
        assert isinstance(controller_for(policy), PlanController)
        run = mpcq.simulate(SC, policy, X[0], 6)
        warm = None
        for k in range(6):
            plan = policy.act_sequence(run.x_qs[k], run.x_ref[k], warm_start=warm)
            assert np.array_equal(run.patterns[k], plan[0])
            warm = np.vstack([plan[1:], np.zeros((1, M), np.int8)])
    finally:
        policy.decode = "search"
    assert isinstance(controller_for(policy), PolicyController)  # one search from the heads alone
    assert isinstance(controller_for(search), PlanController)
    assert isinstance(controller_for(LevelSearchPolicy(SC, 3, "search")), PolicyController)


class _WorstGuide:
    """A deliberately bad proposer: every channel fully on, whatever the state."""

    kind, horizon, has_labels, description = "surrogate", 3, False, "worst guide"

    def __init__(self, sc):
        self.scenario = sc

    def act_pattern(self, x_qs, x_ref=None, available=None, *, u_prev=None, reference=None):
        u = np.ones(self.scenario.m, np.int8)
        return u if available is None else np.where(available, u, 0).astype(np.int8)


def test_guided_never_optimal_with_a_worse_cost():
    """Certified mode on `paper` against brute force: a bad proposal is corrected, never reported."""
    brute = mpcq.MPC("paper", 3, solver="enumerate")
    for guide in (_WorstGuide(brute.scenario), mpcq.MPC("paper", 3)):
        guided = mpcq.MPC("paper", 3, solver="guided", guide=guide)
        for x_qs, x_ref in _instances(15, 1.5, 5):
            x_qs, x_ref = x_qs[:2], x_ref[:2]
            a, b = brute.solve(x_qs, x_ref), guided.solve(x_qs, x_ref)
            assert b.status == "optimal" and b.cost <= a.cost + 1e-9 * (1 + abs(a.cost))
            assert b.cost >= a.cost - 1e-9 * (1 + abs(a.cost))
    # the MPC's rollout (re-solved at each predicted state) is a proposal like any other
    assert guided._solver.stats["proposed"] == 15


def test_guided_time_limit_is_not_optimal(pipeline):
    _, policy = pipeline
    exact = mpcq.MPC(SC, 3)
    rng = np.random.default_rng(1)
    hardest = max(
        ((x_ref + 0.5 * rng.normal(size=4), x_ref) for x_ref in 2 * rng.normal(size=(50, 4))),
        key=lambda pair: exact.solve(*pair).nodes,
    )
    assert exact.solve(*hardest).nodes > 64  # more than one slice of the search
    guided = mpcq.MPC(SC, 3, solver="guided", guide=_WorstGuide(SC), time_limit=1e-6)
    assert guided.solve(*hardest).status == "time_limit"


def test_guided_refuses_without_a_guide():
    with pytest.raises(MpcqInputError, match="guide"):
        mpcq.MPC("paper", 3, solver="guided")
    with pytest.raises(MpcqInputError, match="not 'paper'"):
        mpcq.MPC("paper", 3, solver="guided", guide=_WorstGuide(SC))


def test_support_warns_once_outside_and_guided_defers(pipeline):
    data, policy = pipeline
    policy = load_policy(data.parent / "model")  # a fresh run: nothing counted, nothing warned
    table, _ = ds.load_dataset(data)
    X, Xr = ds.vectors(table, "x_qs"), ds.vectors(table, "x_ref")
    box = policy.meta["support"]
    assert box["kind"] == "box" and len(box["low"]) == 12
    assert policy.in_support(X, Xr).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error", OutOfSupportWarning)
        for i in range(0, 1200, 120):  # training states: silent
            policy.act_pattern(X[i], Xr[i])
    assert policy.out_of_support == 0
    far = 3.0 * X[:5]  # three times as far out as the training starts (unit ball)
    assert not policy.in_support(far, far).any()
    with pytest.warns(OutOfSupportWarning, match="outside the support"):
        policy.act_pattern(far[0], far[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error", OutOfSupportWarning)  # once per run: no second warning
        policy.act_pattern_batch(far[1:], far[1:])
    assert policy.out_of_support == 5
    guided = mpcq.MPC(SC, 3, solver="guided", guide=policy)
    sol = guided.solve(far[0], far[0])
    assert sol.status == "optimal" and guided._solver.stats["deferred"] == 1
    assert sol.cost == pytest.approx(mpcq.MPC(SC, 3).solve(far[0], far[0]).cost, rel=1e-9)


def test_cli_generate_and_train_past_the_alphabet(tmp_path):
    """`mpcq generate` and `mpcq train-surrogate` on a built-in 32-channel scenario, as a user runs them."""
    import subprocess
    import sys

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "mpcq", *args], capture_output=True, text=True, timeout=300
        )

    data, model = tmp_path / "m32.parquet", tmp_path / "model"
    gen = run("generate", "--scenario", "overcomplete-m32", "--n", "200", "--steps", "10", "--out", str(data))
    assert gen.returncode == 0, gen.stderr
    common = ("train-surrogate", "--data", str(data), "--scenario", "overcomplete-m32", "--epochs", "2")
    refused = run(*common, "--head", "classes", "--out", str(model))
    assert refused.returncode == 2 and "Traceback" not in refused.stderr
    assert "--head channels" in refused.stderr
    bad = run(*common, "--decode", "beam", "--out", str(model))
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "unknown decode" in bad.stderr
    # one DAgger round: the policy drives 100 rows' worth of trajectories, labelled by exact
    trained = run(
        *common, "--decode", "argmax", "--dagger-rounds", "1", "--dagger-rows", "100", "--out", str(model)
    )
    assert trained.returncode == 0, trained.stderr
    assert "per channel" in trained.stdout and "DAgger" in trained.stdout
    policy = load_policy(model, "overcomplete-m32")
    assert isinstance(policy, ChannelPolicy) and policy.decode == "argmax"
    assert policy.meta["training"]["dagger"]["rows_trained"] == [200, 300]
    assert ds.read_metadata(model / "dagger" / "round-1.parquet")["driver"].startswith("surrogate")
