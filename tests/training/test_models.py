"""Networks, the cloned policy and policy files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from demokit.errors import ConfigError
from demokit.training.models import (
    AtariCNNFamily,
    AtariNet,
    ClonedPolicy,
    DiscreteMLP,
    DiscreteMLPFamily,
    JointMLPFamily,
    JointMLPs,
    build_model,
    check_act,
    per_sample_loss,
)
from demokit.training.policy import (
    Policy,
    PolicyError,
    load_payload,
    load_policy,
    register_policy_kind,
    save_policy,
)


def test_shapes() -> None:
    assert DiscreteMLP(2, 3)(torch.zeros(5, 2)).shape == (5, 3)
    assert JointMLPs(11)(torch.zeros(5, 11)).shape == (5, 3, 3)
    net = AtariNet()
    assert net(torch.zeros(2, 4, 84, 84, dtype=torch.uint8)).shape == (2, 9)
    convs = [m for m in net.conv if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (32, (8, 8), (4, 4)),
        (64, (4, 4), (2, 2)),
        (64, (3, 3), (1, 1)),
    ]
    assert net.head[0].out_features == 512
    hidden = [
        m.out_features for m in DiscreteMLP(2, 3, (7, 5)).net if isinstance(m, torch.nn.Linear)
    ]
    assert hidden == [7, 5, 3]


def test_joint_loss_sums_the_heads() -> None:
    logits = torch.randn(4, 3, 3)
    targets = torch.randint(0, 3, (4, 3))
    expected = sum(
        torch.nn.functional.cross_entropy(logits[:, j], targets[:, j], reduction="none")
        for j in range(3)
    )
    assert torch.allclose(per_sample_loss(logits, targets), expected)


def test_act_modes() -> None:
    joints, discrete = JointMLPFamily(11, 3), DiscreteMLPFamily(2, 3)
    assert check_act(joints, None) == "expected"
    assert check_act(discrete, None) == "sample"
    assert check_act(AtariCNNFamily(9, 4), None) == "sample"
    with pytest.raises(ConfigError, match="expected"):
        check_act(discrete, "expected")
    with pytest.raises(ConfigError, match="act"):
        check_act(joints, "mean")


def _hopper_policy(act: str) -> ClonedPolicy:
    model = JointMLPs(11)
    with torch.no_grad():  # make the heads prefer class 2 (+1), 0 (-1), 1 (0) by a margin
        for head, favourite in zip(model.heads, (2, 0, 1), strict=True):
            head[-1].weight.zero_()
            head[-1].bias.copy_(torch.tensor([0.0, 0.0, 0.0]))
            head[-1].bias[favourite] = 2.0
    spec = {"family": "joint_mlp", "in_dim": 11, "joints": 3, "hidden": [20, 20]}
    return ClonedPolicy(model, spec, "demokit/HopperRR-v0", act=act)


def test_hopper_actions() -> None:
    obs = np.zeros(11, np.float32)
    p = np.exp([2.0, 0, 0]) / np.exp([2.0, 0, 0]).sum()
    expected = _hopper_policy("expected").act(obs)
    assert expected.shape == (3,)
    assert expected[0] == pytest.approx(p[0] - p[1], abs=1e-5)  # E = p(+1) - p(-1)
    assert expected[1] == pytest.approx(p[1] - p[0], abs=1e-5)
    assert expected[2] == pytest.approx(0.0, abs=1e-6)
    assert _hopper_policy("argmax").act(obs).tolist() == [1.0, -1.0, 0.0]
    sampler = _hopper_policy("sample")
    sampler.seed(3)
    draws = np.array([sampler.act(obs) for _ in range(300)])
    assert set(np.unique(draws)) <= {-1.0, 0.0, 1.0}
    assert (draws[:, 0] == 1.0).mean() == pytest.approx(p[0], abs=0.1)
    sampler.seed(3)
    again = np.array([sampler.act(obs) for _ in range(300)])
    assert np.array_equal(draws, again)


def test_policy_file_roundtrip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    spec = {"family": "discrete_mlp", "in_dim": 2, "n_actions": 3, "hidden": [8]}
    model = build_model(spec)
    payload = {
        "kind": "bc",
        "task_id": "demokit/MountainCarRR-v0",
        "task_kwargs": {},
        "config": {"act": "argmax"},
        "model": spec,
        "state": model.state_dict(),
        "selection": {"weights": np.array([0.5, 0.5])},
    }
    path = save_policy(tmp_path / "sub" / "p.pt", payload)
    assert sorted(p.name for p in path.parent.iterdir()) == ["p.pt"]  # no temp file left
    policy = load_policy(path)
    assert isinstance(policy, Policy) and policy.kind == "bc"
    obs = np.array([-0.5, 0.01], np.float32)
    want = int(model(torch.from_numpy(obs)[None]).argmax())
    assert policy.act(obs) == want
    assert load_payload(path)["selection"]["weights"].tolist() == [0.5, 0.5]


def test_policy_file_errors(tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match="missing"):
        save_policy(tmp_path / "a.pt", {"kind": "bc"})
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "nope.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a policy")
    with pytest.raises(PolicyError, match="not a zip archive"):
        load_policy(tmp_path / "junk.pt")
    save_policy(
        tmp_path / "x.pt",
        {"kind": "no-such-kind", "task_id": "t", "task_kwargs": {}, "config": {}, "state": {}},
    )
    with pytest.raises(PolicyError, match="registered policy kind"):
        load_policy(tmp_path / "x.pt")


def test_registry_refuses_a_second_loader() -> None:
    def one(payload):  # type: ignore[no-untyped-def]
        return payload

    def two(payload):  # type: ignore[no-untyped-def]
        return payload

    register_policy_kind("test-kind-a", one)
    register_policy_kind("test-kind-a", one)  # same loader again: fine
    with pytest.raises(ConfigError, match="already registered"):
        register_policy_kind("test-kind-a", two)


def test_families_come_from_the_spaces() -> None:
    import gymnasium as gym

    from demokit.training.models import AtariCNNFamily, family_for

    vec = gym.spaces.Box(-1, 1, (5,))
    mlp = family_for(vec, gym.spaces.Discrete(4))
    assert isinstance(mlp, DiscreteMLPFamily) and (mlp.in_dim, mlp.n_actions) == (5, 4)
    joints = family_for(vec, gym.spaces.Box(-1.0, 1.0, (2,)))
    assert isinstance(joints, JointMLPFamily) and (joints.in_dim, joints.joints) == (5, 2)
    assert joints.spec([8])["joints"] == 2 and joints.default_act == "expected"
    frames = family_for(gym.spaces.Box(0, 255, (50, 40, 3), np.uint8), gym.spaces.Discrete(6))
    assert isinstance(frames, AtariCNNFamily) and frames.frames
    assert frames.spec([64], frames_per_step=4)["n_actions"] == 6
    assert build_model(frames.spec([64]))(torch.zeros(1, 4, 84, 84, dtype=torch.uint8)).shape == (
        1,
        6,
    )
    with pytest.raises(ConfigError, match="Expected a task with vector or RGB-frame"):
        family_for(vec, gym.spaces.Box(-2.0, 2.0, (2,)))  # torques beyond -1/0/+1


def test_task_families_and_old_policy_specs() -> None:
    from demokit.training.models import family_from_spec, family_of

    mc = family_of("mountaincar-rr")
    assert isinstance(mc, DiscreteMLPFamily) and (mc.in_dim, mc.n_actions) == (2, 3)
    old = {"family": "mountaincar", "in_dim": 2, "n_actions": 3, "hidden": [8]}
    assert family_from_spec(old).name == "discrete_mlp"
    assert isinstance(build_model(old), DiscreteMLP)
    with pytest.raises(ConfigError, match="model family"):
        family_from_spec({"family": "lstm"})


def test_a_pinball_clone_launches_the_ball_with_its_default_act() -> None:
    # A clone whose likeliest action is DOWN everywhere keeps the plunger pulled for
    # ever when it plays its likeliest action; by default it samples, and lets go.
    pytest.importorskip("ale_py")
    from demokit.envs import make_task
    from demokit.recorder.scripted import PinballDemonstrator

    task = "demokit/VideoPinballRR-v0"
    from demokit.training.models import family_of

    family = family_of(task)
    spec = family.spec([16])
    torch.manual_seed(0)
    model = build_model(spec)
    with torch.no_grad():
        last = model.head[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[PinballDemonstrator.DOWN] = 2.0
    env = make_task(task)
    left = {}
    try:
        for act in (None, "argmax"):
            policy = ClonedPolicy(model, spec, task, act=act)
            obs, _ = env.reset(seed=0)
            policy.reset()
            policy.seed(0)
            left[act] = False
            for _ in range(600):
                obs, *_, info = env.step(policy.act(obs))
                ch = info["channels"]
                if (ch["ball_x"], ch["ball_y"]) != PinballDemonstrator.PLUNGER_BALL:
                    left[act] = True
                    break
    finally:
        env.close()
    assert left == {None: True, "argmax": False}


def test_eval_says_when_max_steps_cuts_episodes_shorter_than_the_demonstrations(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from demokit.cli import main

    spec = {"family": "discrete_mlp", "in_dim": 2, "n_actions": 3, "hidden": [8]}
    payload = {
        "kind": "bc",
        "task_id": "demokit/MountainCarRR-v0",
        "task_kwargs": {},
        "config": {"act": "argmax"},
        "model": spec,
        "state": build_model(spec).state_dict(),
        "dataset": {"steps": 2000, "episodes": 10},  # 200 steps a demonstration
    }
    path = save_policy(tmp_path / "p.pt", payload)
    args = ["eval", str(path), "--episodes", "1", "--json"]
    assert main([*args, "--max-steps", "50"]) == 0
    out = capsys.readouterr()
    notes = [line for line in out.err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "equal length" in notes[0] and "200" in notes[0]
    assert "note:" not in out.out  # the JSON stays clean
    for more in (["--max-steps", "200"], []):
        assert main([*args, *more]) == 0
        assert "note:" not in capsys.readouterr().err
