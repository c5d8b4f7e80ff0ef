"""agent.compile: compiled pieces agree with eager on fixed inputs; no compiler means eager with a warning."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from sensei.agent import Agent
from sensei.agent import compiled as compiled_mod
from sensei.config import load_config

OBS = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)})


def _batch(b=2, t=3, actions=3):
    rng = np.random.default_rng(0)
    batch = {"image": torch.from_numpy(rng.integers(0, 256, (b, t, 64, 64, 3), dtype=np.uint8)),
             "action": torch.nn.functional.one_hot(torch.from_numpy(rng.integers(0, actions, (b, t))), actions).float(),
             "reward": torch.from_numpy(rng.normal(size=(b, t)).astype(np.float32)),
             "is_first": torch.zeros(b, t, dtype=torch.bool), "is_terminal": torch.zeros(b, t, dtype=torch.bool)}
    batch["is_first"][:, 0] = True
    return batch


def _agent(compile_: bool, tmp_path) -> Agent:
    torch.manual_seed(0)
    # Three steps: dynamo unrolls the RSSM's loop, so a short sequence keeps the compile short.
    cfg = load_config("debug", ["behavior.name=p2e", "agent.device=cpu", "agent.batch_size=2", "agent.batch_length=3",
                                f"agent.compile={str(compile_).lower()}", f"agent.compile_cache={tmp_path / 'cache'}"])
    return Agent(OBS, gym.spaces.Discrete(3), cfg)


def test_without_a_compiler_the_agent_warns_once_and_runs_eagerly(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(compiled_mod, "compiler_available", lambda: False)
    agent = _agent(True, tmp_path)
    assert agent.compiled == ()
    assert capsys.readouterr().err.count("no C++ compiler") == 1
    agent.train_step(_batch())


@pytest.mark.slow
@pytest.mark.skipif(not compiled_mod.compiler_available(), reason="no C++ compiler for inductor")
def test_compiled_world_model_loss_and_gradients_match_eager(tmp_path):
    """Debug size, one update's world-model loss and gradients: compiled vs eager within 1e-4 relative
    (inductor reorders float sums; measured differences here ~1e-6)."""
    import torch._inductor.config as inductor_config

    # The RSSM samples its latents: make compiled random ops draw from eager's generator, as eager does.
    inductor_config.fallback_random = True
    eager, comp = _agent(False, tmp_path), _agent(True, tmp_path)
    comp.nets.load_state_dict(eager.nets.state_dict())
    assert "world_model" in comp.compiled
    results = []
    for agent in (eager, comp):
        data = agent._prepare(_batch())
        torch.manual_seed(1)
        loss, parts, _ = agent.steps.world_model_loss(data)
        agent.world_model.zero_grad()
        loss.backward()
        grads = torch.cat([p.grad.flatten() for p in agent.world_model.parameters() if p.grad is not None])
        results.append((loss.detach(), {k: v.detach() for k, v in parts.items()}, grads))
    (l0, p0, g0), (l1, p1, g1) = results
    torch.testing.assert_close(l1, l0, rtol=1e-4, atol=1e-4)
    for name in p0:
        torch.testing.assert_close(p1[name], p0[name], rtol=1e-4, atol=1e-4)
    assert torch.linalg.vector_norm(g1 - g0) <= 1e-3 * torch.linalg.vector_norm(g0)
    assert any((tmp_path / "cache").rglob("fxgraph/*")), "the compiled graphs were not cached in agent.compile_cache"


def test_an_unknown_piece_is_a_config_error(tmp_path):
    from sensei.errors import ConfigError

    cfg = load_config("debug", ["agent.device=cpu", "agent.compile=true", "agent.compile_pieces=[decoder]"])
    with pytest.raises(ConfigError, match="agent.compile_pieces"):
        Agent(OBS, gym.spaces.Discrete(3), cfg)


@pytest.mark.slow
@pytest.mark.skipif(not compiled_mod.compiler_available(), reason="no C++ compiler for inductor")
def test_compiled_actor_critic_losses_and_gradients_match_eager(tmp_path):
    """The ``actor_critic`` piece: on one fixed imagined trajectory, the compiled lambda-returns, actor
    loss and critic loss and the actor's and critics' gradients agree with eager within 1e-4 relative."""
    from sensei.agent.behaviors import imagined_rewards

    torch.manual_seed(0)
    cfg = load_config("debug", ["behavior.name=p2e", "agent.device=cpu", "agent.batch_size=2", "agent.batch_length=8",
                                "agent.horizon=3", "agent.compile=true", "agent.compile_pieces=[actor_critic]",
                                f"agent.compile_cache={tmp_path / 'cache'}"])
    comp = Agent(OBS, gym.spaces.Discrete(3), cfg)
    eager = Agent(OBS, gym.spaces.Discrete(3), load_config("debug", [
        "behavior.name=p2e", "agent.device=cpu", "agent.batch_size=2", "agent.batch_length=8", "agent.horizon=3"]))
    assert comp.compiled == ("actor_critic",)
    eager.nets.load_state_dict(comp.nets.state_dict())
    with torch.no_grad():  # one imagined trajectory, shared by both
        rssm, n = eager.world_model.rssm, 16
        index = torch.randint(0, rssm.classes, (n, rssm.stoch))
        start = {"deter": torch.randn(n, rssm.deter), "cont": torch.ones(n),
                 "stoch": torch.nn.functional.one_hot(index, rssm.classes).float().flatten(1)}
        traj = eager.world_model.imagine(eager.expl_ac.actor, start, False)
        rewards = imagined_rewards(eager.expl_ac.sources, eager.world_model, eager.ensemble, traj)
    out = []
    for agent in (eager, comp):
        ac, steps = agent.expl_ac, agent.steps
        returns = steps.returns["expl_ac"](traj, rewards)
        adv = {name: ret - value[:-1] for name, (ret, value) in returns.items()}
        actor_loss, _ = steps.actor_loss["expl_ac"](traj, sum(adv.values()), traj["weight"])
        rets = {k: r for k, (r, _v) in returns.items()}
        critic_loss, _ = steps.critic_loss["expl_ac"](traj["feat"][:-1], rets, traj["weight"])
        ac.zero_grad()
        (actor_loss + critic_loss).backward()
        grads = torch.cat([p.grad.flatten() for p in ac.parameters() if p.grad is not None])
        out.append((torch.stack([r for r, _ in returns.values()]), actor_loss.detach(), critic_loss.detach(), grads))
    (r0, a0, c0, g0), (r1, a1, c1, g1) = out
    torch.testing.assert_close(r1, r0, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(a1, a0, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(c1, c0, rtol=1e-4, atol=1e-6)
    assert g0.abs().sum() > 0 and torch.linalg.vector_norm(g1 - g0) <= 1e-4 * torch.linalg.vector_norm(g0)


def test_auto_compiles_only_long_cpu_runs_with_a_compiler(monkeypatch):
    from sensei.agent.compiled import decide

    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(compiled_mod, "compiler_available", lambda: True)
    assert decide(True, cpu, None, 1000)[0] and not decide(False, cpu, 10**6, 1000)[0]
    assert decide("auto", cpu, 1000, 1000) == (True, "agent.compile=auto: compiling (1000 updates planned >= 1000)")
    wanted, why = decide("auto", cpu, 999, 1000)
    assert not wanted and "999 updates planned < agent.compile_min_updates=1000" in why
    assert not decide("auto", cpu, None, 0)[0]  # an agent built outside a run
    assert not decide("auto", cuda, 10**6, 0)[0]  # not measured on GPUs
    monkeypatch.setattr(compiled_mod, "compiler_available", lambda: False)
    wanted, why = decide("auto", cpu, 10**6, 1000)
    assert not wanted and "no C++ compiler" in why


@pytest.mark.parametrize("min_updates, compiles", [(1, True), (10**6, False)])
def test_a_run_plans_its_updates_and_auto_decides_by_them(monkeypatch, tmp_path, min_updates, compiles):
    """The loop tells the agent how many updates the run will do; auto compiles (here: a stand-in for
    step_functions) when that reaches agent.compile_min_updates, and run.json / config.yaml say why."""
    pytest.importorskip("minigrid")
    import json

    import sensei.agent.agent as agent_module
    from sensei.run import TrainingRun

    calls = []
    monkeypatch.setattr(compiled_mod, "compiler_available", lambda: True)
    real = agent_module.step_functions

    def stand_in(world_model, ensemble, actor_critics, pieces, cache, device):
        if pieces:
            calls.append(pieces)
        return dataclasses.replace(real(world_model, ensemble, actor_critics), compiled=pieces)

    monkeypatch.setattr(agent_module, "step_functions", stand_in)
    cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5", "env.max_steps=20", "run.steps=80", "run.prefill=64",
                                "run.progress=false", "agent.device=cpu", "agent.compile=auto",
                                f"agent.compile_min_updates={min_updates}"])
    counters = TrainingRun(cfg, tmp_path / "run").run()
    assert counters["updates"] > 0
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert f"({counters['updates']} updates planned" in info["compile"]["reason"]
    assert bool(calls) is compiles and bool(info["compile"]["pieces"]) is compiles
    assert info["compile"]["reason"] in (tmp_path / "run" / "config.yaml").read_text()


def test_the_cache_goes_where_configured_even_after_torch_wrote_its_default(monkeypatch, tmp_path):
    """torch sets $TORCHINDUCTOR_CACHE_DIR to /tmp/torchinductor_<user> when dynamo is imported (an Adam
    does it); that is not the user's choice, and the cache still goes to agent.compile_cache or
    $SENSEI_CACHE_DIR/inductor. A directory the user set in the variable is kept."""
    from torch._inductor.runtime.cache_dir_utils import cache_dir as inductor_cache_dir
    from torch._inductor.runtime.cache_dir_utils import default_cache_dir

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", default_cache_dir())
    monkeypatch.setenv("SENSEI_CACHE_DIR", str(tmp_path / "sensei"))
    ours = (tmp_path / "sensei" / "inductor").resolve()
    assert compiled_mod.configure_cache() == ours and inductor_cache_dir() == str(ours)
    assert compiled_mod.configure_cache(tmp_path / "given") == (tmp_path / "given").resolve()
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "users"))
    assert compiled_mod.configure_cache() == (tmp_path / "users").resolve() == Path(inductor_cache_dir())
