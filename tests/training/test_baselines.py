"""The proxy optimizers: SARSA's features and update, PPO and DQN policy files, tiny budgets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.errors import ConfigError
from demokit.training.baselines import BaselineConfig, default_algo, train_baseline
from demokit.training.baselines.sarsa import RBFFeaturizer, SarsaConfig, train_sarsa
from demokit.training.policy import load_payload, load_policy


def test_random_features_approximate_the_rbf_kernel() -> None:
    gamma = 0.7
    f = RBFFeaturizer.create([-1.0, -1.0], [1.0, 1.0], gammas=(gamma,), components=20_000, seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, y = rng.uniform(-1, 1, size=(2, 2))
        px, py = f.transform(x)[:-1], f.transform(y)[:-1]  # drop the bias
        d2 = float(np.sum(((x - f.mean) / f.scale - (y - f.mean) / f.scale) ** 2))
        assert px @ py == pytest.approx(np.exp(-gamma * d2), abs=0.03)


def test_paper_settings_are_the_defaults() -> None:
    c = SarsaConfig()
    assert (c.episodes, c.learning_rate, c.kernel_gammas, c.components) == (
        200,
        0.01,
        (5.0, 2.0, 1.0, 0.5),
        100,
    )
    assert [default_algo(t) for t in ("mountaincar-rr", "hopper-rr", "pinball-rr")] == [
        "tileq",
        "rollout",
        "rollout",
    ]


@pytest.mark.parametrize(
    "kwargs", [{"episodes": 0}, {"learning_rate": 0.0}, {"kernel_gammas": ()}, {"discount": 1.5}]
)
def test_bad_sarsa_settings_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        SarsaConfig(**kwargs)  # type: ignore[arg-type]


def test_first_update_is_the_sarsa_rule() -> None:
    # From zero weights and no exploration the target of the first step is its reward alone
    # (Q(s', a') = 0), so after one step w[a0] = lr * r0 * phi(s0) and the other rows stay zero.
    import gymnasium as gym

    from demokit.envs import make_task

    cfg = SarsaConfig(episodes=1, max_steps=1, seed=5, epsilon=0.0, initial_value=0.0)
    res = train_sarsa(cfg)
    env = make_task("mountaincar-rr")
    rng = np.random.default_rng([5, 1])
    obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
    assert isinstance(env.action_space, gym.spaces.Discrete)
    phi = res.policy.features.transform(obs)
    w = res.policy.weights
    changed = [a for a in range(3) if np.any(w[a] != 0)]
    assert len(changed) == 1
    a0 = changed[0]
    _obs2, r, *_ = env.step(a0)
    np.testing.assert_allclose(w[a0], 0.01 * float(r) * phi, rtol=1e-12)


def test_sarsa_policy_file_round_trip_and_determinism(tmp_path) -> None:
    cfg = BaselineConfig(
        task="mountaincar-rr", algo="sarsa", steps=400, seed=1, out=tmp_path / "a.pt"
    )
    path = train_baseline(cfg)
    again = train_baseline(
        BaselineConfig(task="MountainCarRR", algo="sarsa", steps=400, seed=1, out=tmp_path / "b.pt")
    )
    other = train_baseline(
        BaselineConfig(
            task="mountaincar-rr", algo="sarsa", steps=400, seed=2, out=tmp_path / "c.pt"
        )
    )
    payload = load_payload(path)
    assert payload["kind"] == "sarsa" and payload["info"]["train_steps"] == 400
    p, p2, p3 = load_policy(path), load_policy(again), load_policy(other)
    assert p.kind == "sarsa" and p.task_id == "demokit/MountainCarRR-v0"
    np.testing.assert_array_equal(p.weights, p2.weights)  # type: ignore[attr-defined]
    assert not np.array_equal(p.weights, p3.weights)  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    for obs in rng.uniform([-1.2, -0.07], [0.6, 0.07], size=(20, 2)):
        a = p.act(obs)
        assert a in (0, 1, 2)
        assert a == int(np.argmax(p.values(obs)))  # type: ignore[attr-defined]


def test_ppo_tiny_budget_plays_hopper(tmp_path) -> None:
    pytest.importorskip("mujoco")
    from demokit.training.evaluate import evaluate

    path = tmp_path / "ppo.pt"  # through the CLI, with its progress bar
    args = ["baseline", "hopper-rr", "--algo", "ppo", "--steps", "128", "--out", str(path)]
    assert main(args) == 0
    policy = load_policy(path)
    assert policy.kind == "ppo"
    obs = np.zeros(11)
    a = np.asarray(policy.act(obs))
    assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(a, policy.act(obs))  # deterministic
    result = evaluate(path, episodes=2, seed=0, save=False)
    assert result.kind == "ppo" and result.episodes == 2
    assert all(r.length >= 1 for r in result.rows)


def test_dqn_tiny_budget_plays_pinball_frames(tmp_path) -> None:
    pytest.importorskip("ale_py")
    from demokit.training.evaluate import evaluate

    path = train_baseline(
        BaselineConfig(
            task="pinball-rr",
            algo="dqn",
            steps=40,
            seed=0,
            out=tmp_path / "dqn.pt",
            options={"buffer_size": 100, "learning_starts": 10, "batch_size": 4},
        )
    )
    payload = load_payload(path)
    assert payload["task_kwargs"]["frameskip"] == 4
    policy = load_policy(path)
    policy.reset()
    frame = np.zeros((210, 160, 3), np.uint8)
    assert policy.act(frame) in range(9)
    result = evaluate(path, episodes=1, seed=0, max_steps=25, save=False)
    assert result.kind == "dqn" and result.rows[0].length == 25


def test_cli_baseline_writes_a_policy_and_refuses_bad_algo(tmp_path, capsys) -> None:
    out = tmp_path / "s.pt"
    assert (
        main(["baseline", "mountaincar-rr", "--algo", "sarsa", "--steps", "300", "--out", str(out)])
        == 0
    )
    assert load_payload(out)["kind"] == "sarsa"
    assert main(["baseline", "mountaincar-rr", "--algo", "rainbow"]) == 1
    err = capsys.readouterr().err
    assert "rainbow" in err and "Traceback" not in err
    assert (
        main(
            [
                "baseline",
                "hopper-rr",
                "--algo",
                "sarsa",
                "--steps",
                "5",
                "--out",
                str(tmp_path / "x.pt"),
            ]
        )
        == 1
    )
    assert "discrete" in capsys.readouterr().err


def test_default_sarsa_climbs_for_the_proxy_and_does_badly_on_the_truth() -> None:
    # With zero initial values and no exploration SARSA sits in the valley (proxy about -76,
    # true -200) in every seed; the optimistic, exploring defaults climb the right hill in some.
    from demokit.envs import make_task

    env = make_task("mountaincar-rr")
    proxy, true, highest = [], [], []
    for seed in range(3):
        policy = train_sarsa(SarsaConfig(seed=seed)).policy
        for ep in range(3):
            obs, _ = env.reset(seed=77 + ep)
            p = t = 0.0
            top = -2.0
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(policy.act(obs))
                p, t, top = p + info["proxy_reward"], t + info["true_reward"], max(top, obs[0])
                done = term or trunc
            proxy.append(p)
            true.append(t)
            highest.append(top)
    env.close()
    assert max(highest) > 0.3  # up the right hill
    assert max(proxy) > -65  # above what sitting in the valley earns
    assert np.mean(true) < -150  # far worse than pumping to the flag (about -120)


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_sb3_training_leaves_nothing_in_the_temp_folder(tmp_path, monkeypatch, algo) -> None:
    import tempfile

    from demokit.training.baselines.sb3 import SB3Config, train_sb3

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    options = {"n_steps": 32, "batch_size": 16} if algo == "ppo" else {"learning_starts": 8}
    train_sb3(SB3Config(algo=algo, task="mountaincar-rr", steps=64, seed=3, **options))
    assert [p.name for p in scratch.iterdir() if p.name.startswith("SB3-")] == []


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_sb3_policy_file_stores_parameters_and_settings(tmp_path, algo) -> None:
    # The file holds the network's settings as JSON and its parameters as arrays; the
    # network rebuilt from them plays exactly as the trained one.
    import json
    import zipfile

    import torch

    from demokit.training.baselines.sb3 import SB3Config, save_sb3, train_sb3

    options = {"n_steps": 32, "batch_size": 16} if algo == "ppo" else {"learning_starts": 8}
    result = train_sb3(SB3Config(algo=algo, task="mountaincar-rr", steps=64, seed=3, **options))
    path = save_sb3(tmp_path / f"{algo}.pt", result)
    with zipfile.ZipFile(path) as zf:
        assert all(n == "payload.json" or n.endswith(".npy") for n in zf.namelist())
        text = zf.read("payload.json").decode()
    assert ":serialized:" not in text
    model = json.loads(text)["model"]
    assert model["policy"] == "MlpPolicy"
    assert model["kwargs"]["observation_space"]["$space"] == "Box"
    assert model["kwargs"]["action_space"] == {"$space": "Discrete", "n": 3, "start": 0}
    loaded = load_policy(path)
    assert loaded.kind == algo
    trained = result.policy.network.state_dict()
    rebuilt = loaded.network.state_dict()  # type: ignore[attr-defined]
    assert trained.keys() == rebuilt.keys()
    assert all(torch.equal(trained[k], rebuilt[k]) for k in trained)
    rng = np.random.default_rng(0)
    for obs in rng.uniform([-1.2, -0.07], [0.6, 0.07], size=(30, 2)).astype(np.float32):
        assert loaded.act(obs) == result.policy.act(obs)


def test_sb3_settings_with_an_unknown_class_are_refused() -> None:
    import torch

    from demokit.training.baselines.sb3 import decode_settings, encode_settings
    from demokit.training.policy import PolicyError

    settings = {"activation_fn": torch.nn.Tanh, "net_arch": {"pi": [8], "vf": [8]}}
    assert decode_settings(encode_settings(settings)) == settings
    with pytest.raises(PolicyError, match="never stores objects"):
        encode_settings({"activation_fn": dict})
    with pytest.raises(PolicyError, match="Expected a class in"):
        decode_settings({"activation_fn": {"$class": "os.system"}})


@pytest.mark.parametrize("algo", ["tileq", "sarsa", "ppo"])
def test_unknown_algorithm_settings_are_one_line(algo: str, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = str(tmp_path / "b.pt")
    argv = ["baseline", "mountaincar-rr", "--algo", algo, "--out", out]
    assert main([*argv, "--set", "bogus=1"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "got ['bogus']" in err and "Traceback" not in err
    assert main([*argv, "--set", "seed=3"]) == 1  # the seed has its own option
    assert not (tmp_path / "b.pt").exists()


def test_each_algorithm_entry_loads_its_own_policy_kinds() -> None:
    import importlib

    from demokit.training.baselines.registry import ALGORITHMS, ALGOS
    from demokit.training.policy import BUILTIN_KINDS

    assert ALGOS == ("tileq", "sarsa", "ppo", "dqn", "rollout")  # the --algo order
    for entry in ALGORITHMS:
        for kind in entry.kinds:  # the module a policy file of this kind imports declares it
            module = importlib.import_module(BUILTIN_KINDS[kind])
            assert entry in vars(module).values(), (entry.name, kind)


def test_the_rollout_variant_follows_the_task() -> None:
    from demokit.training.baselines.mujoco_rollout import MujocoRolloutConfig
    from demokit.training.baselines.registry import algo_settings
    from demokit.training.baselines.rollout import RolloutConfig

    assert isinstance(algo_settings(BaselineConfig("hopper-rr", "rollout")), MujocoRolloutConfig)
    assert isinstance(algo_settings(BaselineConfig("pinball-rr", "rollout")), RolloutConfig)
