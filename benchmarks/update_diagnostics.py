"""What an SOS-MARL update feeds each part of the policy: the actor's advantage by group position, and the
gradient norm of each loss term, at chosen updates of an in-process run (docs/LEARNING.md, "The service and
the in-process runner are one computation").

    python benchmarks/update_diagnostics.py --config configs/close-1b2a-10.yaml --updates 150 --every 50 \
        [--set seed=0] [--set loss.match_leader_scale=true]

Per reported update and group position m (0: the leader, 1: the next, ...), over the update's minibatches: the
standard deviation of the critic's Q^m - V^m, of the GAE advantage, of the advantage the actor used, and the
mean absolute value of the used one. Per minibatch: the gradient norm of the actor term (PPO minus the
entropy bonus), the critic terms (TD, anchor, decomposition), the value head and the auxiliary loss over the
trained parameters, before clipping. It wraps the learner's own functions (no second implementation), and
trains exactly as ``benchmarks/bench_learning.py`` does.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path
import sys

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import learner.update as update_module  # noqa: E402
from actors.local_runner import LocalRunner  # noqa: E402
from actors.run_config import load_run_config  # noqa: E402
from actors.wiring import resolve_scenario  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=None, help="run config YAML")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    parser.add_argument("--updates", type=int, default=150)
    parser.add_argument("--every", type=int, default=50, help="report every this many updates")
    args = parser.parse_args()
    config = load_run_config(args.config, args.set)
    runner = LocalRunner(config, resolve_scenario(config))
    learner = runner.trainer.learner
    reporting = [False]
    positions: dict[int, list[tuple[float, float, float, float]]] = defaultdict(list)
    norms: list[dict[str, float]] = []

    actor_advantage = update_module._actor_advantage

    def recorded_advantage(cfg, critic: torch.Tensor, gae_adv: torch.Tensor, mask: torch.Tensor,
                           leader_weight: float | None = None) -> torch.Tensor:
        used = actor_advantage(cfg, critic, gae_adv, mask, leader_weight)
        if reporting[0]:
            for m in range(mask.shape[1]):
                valid = mask[:, m]
                if int(valid.sum()) > 1:
                    positions[m].append((float(critic[:, m][valid].std()), float(gae_adv[:, m][valid].std()),
                                         float(used[:, m][valid].std()), float(used[:, m][valid].abs().mean())))
        return used

    minibatch_loss = type(learner)._minibatch_loss

    def recorded_loss(self, *args: object, **kwargs: object) -> dict[str, torch.Tensor]:
        out = minibatch_loss(self, *args, **kwargs)
        if reporting[0]:
            params = [p for p in self.optimizer.param_groups[0]["params"] if p.requires_grad]
            cfg = self.loss
            terms = {"actor": out["actor"] - cfg.entropy_weight(self.schedule_updates) * out["entropy"],
                     "critic": self._critic_total({k: out[k] for k in ("td", "anchor", "decomposition")}),
                     "value": cfg.value_coef * out["value"], "aux": cfg.aux_coef * out["aux"]}
            row = {}
            for name, term in terms.items():
                grads = torch.autograd.grad(term, params, retain_graph=True, allow_unused=True)
                row[name] = float(torch.sqrt(sum((g.float() ** 2).sum() for g in grads if g is not None)))
            norms.append(row)
        return out

    update_module._actor_advantage = recorded_advantage
    type(learner)._minibatch_loss = recorded_loss
    for update in range(1, args.updates + 1):
        reporting[0] = update % args.every == 0
        positions.clear()
        norms.clear()
        runner.step()
        if not reporting[0]:
            continue
        for m, rows in sorted(positions.items()):
            mean = [sum(r[i] for r in rows) / len(rows) for i in range(4)]
            print(f"update {update} position {m}: critic std {mean[0]:.3f}  gae std {mean[1]:.3f}  "
                  f"used std {mean[2]:.3f}  used |A| {mean[3]:.3f}")
        for row in norms:
            print(f"update {update} minibatch gradient norms: " + "  ".join(f"{k} {v:.2f}" for k, v in row.items()))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
