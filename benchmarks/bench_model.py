"""Speed of the SOS-MARL model on CPU: inference latency of one joint decision and training throughput.

Run from the repository root:

    .venv/bin/python benchmarks/bench_model.py            # about 2 minutes on 2 cores
    .venv/bin/python benchmarks/bench_model.py --compile  # also times torch.compile variants (slow to compile)

Inference: one joint decision of ``Policy.act`` (observation encoding, affect
and related scoring, grouping, group encoding, autoregressive acting; no
critic values) for one environment copy of 10, 20, 100 and 1000 agents, per
grouping mode, in the layout of the paper's Table V. Agents stand at distinct
random cells with density 1/4, so nearly every agent has neighbours within v;
``auto`` runs with tau = 0 so that every candidate pair is an edge and the cap
of 4 binds: the worst case for auto (groups of 4 wherever possible, hence 4
decoder steps), not an untrained scorer that happens to group nobody.

Training: forward + backward + Adam step of every SOS-MARL loss (PPO-clip,
entropy, recursive decomposition, TD through the mixer, auxiliary state
loss), teacher-forced, on minibatches of 4096 agent-samples (256 states x 16
agents in groups of 1-4), in agent-samples per second; its matmul FLOPs are
counted with torch's FlopCounterMode and compared with the measured peak of a
2048^3 float32 matmul in the same run.

All timings are medians of repeats taken in interleaved rounds (every mode
and size once per round), because the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from learner.advantages import normalise_advantages, sequential_advantages  # noqa: E402
from learner.config import GroupingConfig, GroupingMode, ModelConfig  # noqa: E402
from learner.grouping import build_group_index, group_agents, neighbour_pairs, random_scores  # noqa: E402
from learner.losses import (  # noqa: E402
    aux_state_loss,
    entropy_bonus,
    ppo_clip_loss,
    recursive_decomposition_loss,
    td_loss,
)
from learner.networks.actor import action_log_prob  # noqa: E402
from learner.networks.critic import expected_q, group_q, taken_q  # noqa: E402
from learner.policy import Policy  # noqa: E402
from learner.precision import Precision, autocast, native_bf16  # noqa: E402
from learner.state_features import aux_state_targets, entity_sets, nearest_box_features  # noqa: E402

SIZES = (10, 20, 100, 1000)
PAPER_MS = {  # Table V of the paper (RTX 3090 + 13900K), 10 / 20 / 100 agents
    "single": (19.7, 25.3, 89.6),
    "none": (17.3, 17.6, 18.1),
    "auto": (18.0, 19.3, 22.5),
}
ROW_NAMES = {"single": "Single-group", "none": "No-group", "auto": "Auto-group", "random": "Rand-group"}


def machine() -> str:
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (
        f"{platform.processor() or platform.machine()} | {os.cpu_count()} logical CPUs | "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads | load average {load}"
    )


def observations(n_agents: int, rng: np.random.Generator, obs_boxes: int = 3):
    """Random binary observations of one copy and distinct cells at density 1/4: [1, N, ...]."""
    side = int(np.ceil(np.sqrt(4 * n_agents)))
    cells = rng.choice(side * side, size=n_agents, replace=False)
    agent_pos = np.stack([cells // side, cells % side], axis=-1)[None].astype(np.int16)
    grid = (rng.random((1, n_agents, 3 + 2 * obs_boxes, 11, 11)) < 0.1).astype(np.uint8)
    box_mask = rng.random((1, n_agents, obs_boxes)) < 0.7
    return grid, box_mask, agent_pos


def grouping_for(mode: str) -> GroupingConfig:
    return GroupingConfig(mode=GroupingMode(mode), tau=0.0 if mode == "auto" else 0.5, max_group_size=4)


def inference(model: ModelConfig, modes: list[str], rounds: int) -> dict[tuple[str, int], list[float]]:
    rng = np.random.default_rng(0)
    weights = Policy(model).state_dict()
    cases = []
    for mode in modes:
        policy = Policy(model, grouping_for(mode))
        policy.load_state_dict(weights)
        policy.eval()
        for n in SIZES:
            obs = observations(n, rng)
            out = policy.act(*obs, with_values=False)  # warm-up (numba, oneDNN)
            cases.append((mode, n, policy, obs, out.hidden))
    times: dict[tuple[str, int], list[float]] = {(m, n): [] for m, n, *_ in cases}
    for r in range(rounds):
        for mode, n, policy, obs, hidden in cases:
            # single mode at 1000 agents takes ~1 s per decision: time it on a third of the rounds.
            if mode == "single" and n >= 1000 and r % 3:
                continue
            start = time.perf_counter()
            policy.act(*obs, hidden, with_values=False)
            times[(mode, n)].append(time.perf_counter() - start)
    return times


def group_histogram(model: ModelConfig, n: int) -> str:
    obs = observations(n, np.random.default_rng(0))
    out = Policy(model, grouping_for("auto")).act(*obs, with_values=False)
    sizes = np.bincount(np.bincount(out.groups.group_id[0]))[1:]
    return ", ".join(f"{count}x{size}" for size, count in enumerate(sizes, start=1) if count)


def print_table(times: dict[tuple[str, int], list[float]], modes: list[str]) -> None:
    med = {key: statistics.median(v) * 1e3 for key, v in times.items()}
    header = "".join(f"{n:>7d} agents" for n in SIZES)
    print(f"\nTABLE V layout: latency of one joint decision, ms (median; paper RTX 3090 figure in brackets)")
    print(f"{'':14s}{header}")
    for mode in modes:
        cells = []
        for i, n in enumerate(SIZES):
            paper = PAPER_MS.get(mode, ())
            ref = f"[{paper[i]:.1f}]" if i < len(paper) else ""
            cells.append(f"{med[(mode, n)]:7.2f} {ref:>6s}")
        print(f"{ROW_NAMES[mode]:14s}" + "".join(f"{c:>14s}" for c in cells))
    if "auto" in modes and "none" in modes:
        ratios = "".join(f"{med[('auto', n)] / med[('none', n)]:13.2f}x" for n in SIZES)
        print(f"{'auto / none':14s}{ratios}")
    if "single" in modes:
        growth = "".join(f"{med[('single', n)] / med[('single', SIZES[0])]:13.1f}x" for n in SIZES)
        print(f"{'single / s@10':14s}{growth}")
    counts = "".join(f"{max(len(times[(m, n)]) for m in modes):>14d}" for n in SIZES)
    print(f"{'repeats':14s}{counts}   (single at 1000: {len(times.get(('single', 1000), []))})")


# ---- training --------------------------------------------------------------------------------------


def training_batch(n_states: int = 256, n_agents: int = 16, n_boxes: int = 8, seed: int = 0) -> dict:
    """A fixed teacher-forcing minibatch of n_states * n_agents agent-samples with groups of 1..4."""
    rng = np.random.default_rng(seed)
    b = n_states * n_agents
    pos = rng.integers(0, 12, size=(n_states, n_agents, 2))
    pairs = neighbour_pairs(pos, 3.0)
    sigma, w = random_scores(rng, n_states, n_agents, len(pairs))
    gi = build_group_index(group_agents(GroupingConfig(mode=GroupingMode.RANDOM, tau=0.0), pos, sigma, pairs, w))
    index, mask = torch.from_numpy(gi.index), torch.from_numpy(gi.mask)
    gen = torch.Generator().manual_seed(seed)
    box_pos = torch.randint(0, 30, (n_states, n_boxes, 2), generator=gen)
    delivered = torch.rand(n_states, n_boxes, generator=gen) < 0.2
    potential = torch.randint(0, 50, (n_states, n_boxes), generator=gen)
    pos_t = torch.from_numpy(pos)
    box_feats = nearest_box_features(pos_t, box_pos, delivered, potential, 30, 30).reshape(b, -1)
    return {
        "grid": torch.from_numpy((rng.random((b, 9, 11, 11)) < 0.1).astype(np.uint8)),
        "box_mask": torch.from_numpy(rng.random((b, 3)) < 0.7),
        "index": index,
        "mask": mask,
        "group_env": torch.from_numpy(gi.group_env),
        "actions": torch.randint(0, 5, index.shape, generator=gen) * mask,
        "old_log_prob": torch.full(index.shape, -1.6),
        "entities": entity_sets(
            pos_t, torch.randint(0, 5, (n_states, n_agents), generator=gen), box_pos, delivered, potential, 30, 30
        ),
        "aux_target": aux_state_targets(pos_t.reshape(b, 2)[index], box_feats[index], mask),
        "td_target": torch.randn(n_states, generator=gen),
        "samples": b,
        "sizes": np.bincount(gi.sizes)[1:],
    }


def sosmarl_loss(policy: Policy, batch: dict) -> torch.Tensor:
    """Every SOS-MARL loss on one teacher-forced minibatch (coefficients of LossConfig's defaults)."""
    mask, actions = batch["mask"], batch["actions"]
    ev = policy.evaluate(batch["grid"], batch["box_mask"], batch["index"], mask, actions)
    log_prob = action_log_prob(ev.logits, actions)
    probs = torch.softmax(ev.logits, dim=-1).detach()
    q_m, v_m = taken_q(ev.q, actions), expected_q(ev.q, probs)
    adv = normalise_advantages(sequential_advantages(q_m, v_m), mask)
    actor = ppo_clip_loss(log_prob, batch["old_log_prob"], adv, mask, 0.2) - 0.01 * entropy_bonus(ev.logits, mask)
    q_tot = policy.mix(group_q(q_m, mask), ev.encoded, mask, batch["group_env"], batch["entities"])
    critic = td_loss(q_tot, batch["td_target"]) + recursive_decomposition_loss(q_m, v_m, mask)
    return actor + critic + 0.1 * aux_state_loss(ev.aux, batch["aux_target"], mask)


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def matmul_peak_gflops(n: int = 2048, repeats: int = 5, dtype: torch.dtype = torch.float32) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    best = min(time_calls(lambda: a @ b, repeats))
    return 2 * n**3 / best / 1e9


def step_flops(policy: Policy, batch: dict) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        sosmarl_loss(policy, batch).backward()
    policy.zero_grad(set_to_none=True)
    return float(counter.get_total_flops())


def training(model: ModelConfig, repeats: int, compiled: bool, precisions: list[Precision]) -> None:
    batch = training_batch()
    policy = Policy(model)
    optimiser = torch.optim.Adam(policy.parameters(), lr=3e-4, fused=True)

    def make_step(loss_fn: Callable[[Policy, dict], torch.Tensor], precision: Precision = Precision.FP32
                  ) -> Callable[[], None]:
        def step() -> None:
            optimiser.zero_grad(set_to_none=True)
            with autocast(precision, policy.device):
                loss = loss_fn(policy, batch)
            loss.backward()
            optimiser.step()

        return step

    sizes = ", ".join(f"{c}x{s}" for s, c in enumerate(batch["sizes"], start=1))
    print(f"\nTraining: minibatch {batch['samples']} agent-samples in {int(batch['sizes'].sum())} groups ({sizes})")
    peak = matmul_peak_gflops()
    peak_bf16 = matmul_peak_gflops(dtype=torch.bfloat16)
    flops = step_flops(policy, batch)
    print(f"  matmul peak (2048^3, this run): float32 {peak:.0f} GFLOP/s, bfloat16 {peak_bf16:.0f} GFLOP/s "
          f"(native bf16: {native_bf16(policy.device)}); {flops / 1e9:.2f} matmul GFLOP/step")
    rounds: dict[Precision, list[float]] = {p: [] for p in precisions}
    for _ in range(repeats):  # interleaved: both precisions see the same load
        for precision in precisions:
            rounds[precision] += time_calls(make_step(sosmarl_loss, precision), 1, warmup=1)
    for precision, times in rounds.items():
        med = statistics.median(times)
        print(
            f"  eager {precision.value:4s}: {med * 1e3:7.1f} ms/step (min {min(times) * 1e3:.1f}) -> "
            f"{batch['samples'] / med:9.0f} agent-samples/s, {flops / med / 1e9:.1f} GFLOP/s = "
            f"{flops / med / 1e9 / peak:.1%} of the float32 matmul peak"
        )
    if compiled:
        start = time.perf_counter()
        compiled_loss = torch.compile(sosmarl_loss)
        make_step(compiled_loss)()
        compile_s = time.perf_counter() - start
        times = time_calls(make_step(compiled_loss), repeats)
        again = time_calls(make_step(sosmarl_loss), repeats)
        c_med, e_med = statistics.median(times), statistics.median(again)
        print(
            f"  compiled: {c_med * 1e3:7.1f} ms/step -> {batch['samples'] / c_med:9.0f} agent-samples/s "
            f"(compile {compile_s:.0f} s)"
        )
        print(f"  eager again {e_med * 1e3:.1f} ms/step: compiled / eager = {c_med / e_med:.2f}")


def compiled_inference(model: ModelConfig, rounds: int) -> None:
    """Eager vs ``Policy.compile_inference`` (compiled observation encoder) for auto at 1000 agents."""
    obs = observations(1000, np.random.default_rng(0))
    eager = Policy(model, grouping_for("auto")).eval()
    compiled = Policy(model, grouping_for("auto")).eval()
    compiled.load_state_dict(eager.state_dict())
    compiled.compile_inference()
    start = time.perf_counter()
    compiled.act(*obs, with_values=False)
    compile_s = time.perf_counter() - start
    times: dict[str, list[float]] = {"eager": [], "compiled": []}
    for _ in range(rounds):  # interleaved
        for name, policy in (("eager", eager), ("compiled", compiled)):
            times[name].extend(time_calls(lambda p=policy: p.act(*obs, with_values=False), 1, warmup=1))
    e_med, c_med = statistics.median(times["eager"]), statistics.median(times["compiled"])
    print(
        f"\nauto, 1000 agents, one decision: eager {e_med * 1e3:.2f} ms, compiled encoder {c_med * 1e3:.2f} ms "
        f"({e_med / c_med:.2f}x; compile {compile_s:.0f} s)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    parser.add_argument("--rounds", type=int, default=15, help="interleaved inference rounds")
    parser.add_argument("--train-repeats", type=int, default=8, help="timed training steps")
    parser.add_argument("--modes", default="single,none,auto", help="comma-separated grouping modes")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile variants")
    parser.add_argument("--skip-inference", action="store_true", help="time the training step only")
    parser.add_argument("--precisions", default="fp32,bf16", help="training step precisions, interleaved")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = ModelConfig()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    n_params = sum(p.numel() for p in Policy(model).parameters())
    print(f"bench_model: {machine()}")
    print(f"model: d={model.embed_dim}, heads={model.num_heads}, encoder/decoder layers "
          f"{model.encoder_layers}/{model.decoder_layers}, {n_params} parameters")
    print(f"auto-group sizes at 100 agents: {group_histogram(model, 100)}; at 1000: {group_histogram(model, 1000)}")
    if not args.skip_inference:
        start = time.perf_counter()
        print_table(inference(model, modes, args.rounds), modes)
        print(f"(inference part {time.perf_counter() - start:.0f} s)")
    training(model, args.train_repeats, args.compile, [Precision(p.strip()) for p in args.precisions.split(",")])
    if args.compile:
        compiled_inference(model, args.rounds)
    print(f"\nend: {machine()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
