"""Per-step decision time of an LLM policy for 1, 10 and 30 agents: per-agent generation against
batched constrained scoring (the paper's latency limitation, Section 6).

    python benchmarks/inference.py                                  # tiny model, built on the spot
    python benchmarks/inference.py --dataset out/default --model runs/sft_tiny_cpu/base_model \
        --adapter runs/sft_tiny_cpu/adapter --markdown /tmp/bench_inference.md

Methods, all through toolkit.evaluate.policy.LLMPolicy on the same rendered prompts (real
observations of a built dataset's test split):
* per-agent generation (the paper's way): one greedy `generate` of exactly 10 new tokens per agent;
* batched generation: one left-padded `generate` for all agents of the step;
* per-agent scoring: the three responses' log-likelihoods, one forward pass (3 rows) per agent;
* batched scoring: one forward pass over agents x 3 rows (what `toolkit evaluate` uses by default).
Each figure is the median over `--repeats` timed steps after one warm-up step. The paper reports
about 0.2 s per agent per decision for the 7B base model, growing linearly with the agents.

    python benchmarks/inference.py --closed-loop [--scenario C --episodes 1 --steps 40 --device cuda]

`--closed-loop`: decision throughput over real episodes. Scenario C (30 drones) is flown by
the rule policy with every agent's observation recorded; its decision steps are then replayed
through the LLM policy, every agent of a step at once, as the closed loop asks them:
* per-agent generation without cache (the paper's way): `act([observation])` per agent, greedy 10 tokens;
* batched constrained scoring without cache: `act(step's observations)`, one forward pass per step;
* batched constrained scoring with the exact decision cache (what `toolkit evaluate closed-loop`
  flies): the same, answered from the cache where the rendered prompt was seen before in the run.
Times include rendering the prompts. The last line is the ratio of decisions per second, cached
batched scoring over per-agent generation.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _dataset(path: str | None) -> Path:
    if path:
        return Path(path)
    default = ROOT / "out" / "default"
    if (default / "dataset_dict.json").is_file():
        return default
    from toolkit.dataset.build import build

    out = Path(tempfile.gettempdir()) / "bench_inference_ds"
    if not (out / "dataset_dict.json").is_file():
        print(f"building a 3-episode dataset into {out} ...", file=sys.stderr)
        build(ROOT / "experiments" / "datasets" / "default.yaml", {"episodes": 3}, out, workers=1, progress=False)
    return out


def _tiny(dataset: Path, experiment: Path) -> Path:
    """The untrained tiny model of the tiny experiment, built from the dataset's train split."""
    import datasets

    from toolkit.spec.experiment import load_experiment
    from toolkit.train.tiny import build_tiny

    spec = load_experiment(experiment).exp.model.tiny
    out = Path(tempfile.gettempdir()) / "bench_inference_tiny"
    return build_tiny(datasets.load_from_disk(str(dataset))[spec.tokenizer_split], spec, out)


def _time(fn, repeats: int) -> float:
    fn()                                      # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", help="a `toolkit build-dataset` folder (default: out/default, else built)")
    ap.add_argument("--model", help="base model folder or hub id (default: the tiny experiment's model, built)")
    ap.add_argument("--adapter", help="LoRA adapter folder")
    ap.add_argument("--experiment", default=str(ROOT / "experiments" / "sft_tiny_cpu.yaml"),
                    help="experiment whose model.tiny builds the default model")
    ap.add_argument("--agents", type=int, nargs="+", default=[1, 10, 30])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: shared 2-core machine)")
    ap.add_argument("--new-tokens", type=int, default=10, help="tokens per generated answer (the paper: 10)")
    ap.add_argument("--markdown", help="also write the table here")
    ap.add_argument("--device", help="cpu | cuda (default: cuda when available)")
    ap.add_argument("--closed-loop", action="store_true", help="throughput over replayed real episodes (see above)")
    ap.add_argument("--scenario", default="C", help="--closed-loop: declared scenario name or file")
    ap.add_argument("--episodes", type=int, default=1, help="--closed-loop: episodes replayed")
    ap.add_argument("--steps", type=int, default=40, help="--closed-loop: the busiest decision steps replayed per "
                    "episode (0: all)")
    args = ap.parse_args(argv)

    import datasets
    import torch

    from toolkit.evaluate.models import prompt_setup
    from toolkit.spec.manifest import read_manifest
    from toolkit.evaluate.policy import LLMPolicy
    from toolkit.rewards import load_parser

    torch.set_num_threads(args.threads)
    data = _dataset(args.dataset)
    model = args.model or str(_tiny(data, Path(args.experiment)))
    setup = prompt_setup(read_manifest(data))
    policy = LLMPolicy.load(model, args.adapter, renderer=setup.renderer(),
                            parser=load_parser(ROOT / "rulespecs" / "rewards.yaml"), batch_size=max(args.agents),
                            max_new_tokens=args.new_tokens, min_new_tokens=args.new_tokens, device=args.device)
    if args.closed_loop:
        return closed_loop(args, argv, policy, model, data)
    test = datasets.load_from_disk(str(data))["test"]
    distinct: dict = {}          # distinct prompts only: identical ones would be answered once (dedup)
    for p in test["prompt"]:
        distinct.setdefault(tuple((m["role"], m["content"]) for m in p), p)
    pool = list(distinct.values())
    if len(pool) < max(args.agents):
        raise SystemExit(f"the test split has only {len(pool)} distinct prompts")
    step = len(pool) // max(args.agents)
    prompts_all = pool[::step][:max(args.agents)]
    lengths = [len(policy.tokenizer(policy._prefix(p), add_special_tokens=False)["input_ids"]) for p in prompts_all]
    n_params = sum(p.numel() for p in policy.model.parameters())

    def per_agent(decoder, prompts):
        policy.decoder = decoder
        return lambda: [policy.predict([p]) for p in prompts]

    def batched(decoder, prompts):
        policy.decoder = decoder
        return lambda: policy.predict(prompts)

    rows = []
    for n in args.agents:
        prompts = prompts_all[:n]
        t = {}
        for key, make, dec in (("gen_each", per_agent, "generate"), ("gen_batch", batched, "generate"),
                               ("score_each", per_agent, "score"), ("score_batch", batched, "score")):
            fn = make(dec, prompts)
            policy.decoder = dec
            t[key] = _time(fn, args.repeats)
        rows.append((n, t))
        print(f"{n:>3} agents: " + ", ".join(f"{k} {v / n * 1000:.1f} ms/decision" for k, v in t.items())
              + f"; per-agent generation / batched scoring = {t['gen_each'] / t['score_batch']:.1f}x", flush=True)

    load = os.getloadavg()
    lines = [
        "### LLM policy inference: per-agent generation vs batched constrained scoring", "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores visible, torch "
        f"{torch.__version__}, {args.threads} torch thread(s), device {policy.model.device}; load average "
        f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f} at the end.",
        f"Model: {model}{' + ' + args.adapter if args.adapter else ''} ({n_params / 1e6:.2f} M parameters); "
        f"prompts: {len(prompts_all)} distinct test-split prompts of {data}, {min(lengths)}-{max(lengths)} tokens "
        f"(mean {statistics.mean(lengths):.0f}); generation: exactly {args.new_tokens} new tokens, greedy.",
        f"Command: `python benchmarks/inference.py {' '.join(argv if argv is not None else sys.argv[1:])}`".rstrip(), "",
        "Median of %d timed steps after a warm-up, per step and per decision (= step / agents)." % args.repeats, "",
        "| agents | per-agent generation (paper) | batched generation | per-agent scoring | batched scoring "
        "| per-agent gen / batched scoring |",
        "|---:|---:|---:|---:|---:|---:|"]
    for n, t in rows:
        cell = [f"{t[k]:.3f} s ({t[k] / n * 1000:.1f} ms)" for k in ("gen_each", "gen_batch", "score_each", "score_batch")]
        lines.append(f"| {n} | " + " | ".join(cell) + f" | **{t['gen_each'] / t['score_batch']:.1f}x** |")
    last_n, last = rows[-1]
    ratio = last["gen_each"] / last["score_batch"]
    lines += ["", f"At {last_n} agents batched scoring decides {ratio:.1f}x faster per decision than per-agent "
                  f"generation (target: >= 10x): {'met' if ratio >= 10 else 'NOT met'}."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text)
    return 0


def _episode_steps(scenario_name: str, episodes: int, steps: int) -> list[list]:
    """Observations of the decision steps of rule-flown episodes, every agent of a step together:
    per episode the `steps` steps with the most agents (0: all), in time order."""
    from toolkit.evaluate.closed_loop import episode_seed, resolve_scenarios
    from toolkit.sim import load_scenario, rule_policy, run_episode

    path = resolve_scenarios([scenario_name])[scenario_name]
    scen = load_scenario(path)
    rules = rule_policy(ROOT / "rulespecs" / "deconfliction.yaml", scen.sim.decision_interval_s)
    out = []
    for e in range(episodes):
        result = run_episode(scen, episode_seed(0, e), rules, record_observations=True)
        by_step: dict[int, list] = {}
        for step, _, _, obs in result.observations:
            by_step.setdefault(step, []).append(obs)
        busiest = sorted(sorted(by_step), key=lambda k: -len(by_step[k]))[:steps or None]
        out += [by_step[k] for k in sorted(busiest)]
    return out


def closed_loop(args, argv, policy, model: str, data: Path) -> int:
    """Decisions per second over replayed episode steps: per-agent generation, batched scoring,
    batched scoring with the decision cache (one run, the same steps for each)."""
    import torch

    from toolkit.evaluate.cache import DecisionCache

    steps = _episode_steps(args.scenario, args.episodes, args.steps)
    decisions = sum(map(len, steps))

    def run(decoder: str, batched: bool, cache: bool):
        policy.decoder = decoder
        policy.cache = None
        policy.act(steps[0][:1])                       # warm-up (kernels, the shared prefix), uncached
        policy.cache = DecisionCache() if cache else None
        t0 = time.perf_counter()
        for obs in steps:
            if batched:
                policy.act(obs)
            else:
                for o in obs:
                    policy.act([o])
        seconds = time.perf_counter() - t0
        return seconds, (policy.cache.stats() if cache else None)

    methods = {"per-agent generation, no cache (paper)": run("generate", False, False),
               "batched scoring, no cache": run("score", True, False),
               "batched scoring + decision cache": run("score", True, True)}
    base = methods["per-agent generation, no cache (paper)"][0]
    load = os.getloadavg()
    sizes = [len(s) for s in steps]
    lines = ["### Closed-loop decision throughput: per-agent generation vs batched scoring with the decision cache", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores visible, torch "
             f"{torch.__version__}, {args.threads} torch thread(s), device {policy.model.device}; load average "
             f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f} at the end.",
             f"Model: {model}{' + ' + args.adapter if args.adapter else ''}; prompts rendered with {data}'s manifest.",
             f"Episodes: scenario {args.scenario}, {args.episodes} episode(s) flown by the rules, {len(steps)} decision "
             f"steps, {decisions} decisions ({statistics.mean(sizes):.1f} agents per step on average, at most "
             f"{max(sizes)}).",
             f"Command: `python benchmarks/inference.py {' '.join(argv if argv is not None else sys.argv[1:])}`".rstrip(),
             "", "| method | wall (s) | decisions/s | ms/decision | cache hit rate | speed-up |", "|---|---:|---:|---:|---:|---:|"]
    for name, (sec, stats) in methods.items():
        hit = "-" if stats is None else f"{100 * stats['hit_rate']:.1f}%"
        lines.append(f"| {name} | {sec:.2f} | {decisions / sec:.1f} | {1000 * sec / decisions:.2f} | {hit} | "
                     f"{base / sec:.1f}x |")
    ratio = base / methods["batched scoring + decision cache"][0]
    lines += ["", f"Batched scoring with the decision cache: {ratio:.1f}x the decisions per second of per-agent "
                  f"generation (target: >= 10x): {'met' if ratio >= 10 else 'NOT met'}."]
    text = "\n".join(lines) + "\n"
    if args.markdown:
        Path(args.markdown).write_text(text)
    print(text + f"ratio {ratio:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
