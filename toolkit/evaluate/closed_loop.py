"""`toolkit evaluate closed-loop`: Table 3 and Figure 3, LLM agents flying among rule-based ones.

For every (model, scenario, episode) one BlueSky episode is flown: the episode's traffic is
drawn from the scenario by the episode seed, `llm_agents` of its drones (drawn by the same seed,
so every model meets the same traffic and the same LLM seats) fly the model and the rest the
rule engine. Per episode: NMACs split by the pair (L-L both LLM agents, L-R one, R-R none;
All = L-L + L-R as in the paper's caption), the LLM agents' success rate (completed their route
without an NMAC) and the mean flight time of the successful ones; then mean +- std over the
episodes (population std). The rule engine as the "model" flies the LLM seats with the rules, so
its row is the reference a trained model must beat.

Fleet A/B: with `llm_agents="all"` every agent flies the model under test (a rule spec, an LLM
or the rules), so two rule specs are compared as whole fleets. Episode k of every model has the
same seed, hence the same traffic draw; every record carries a fingerprint of its drawn traffic
(`traffic`) and its seat setting, and with two or more models the report adds the paired
comparison of toolkit.evaluate.paired (each model against the first of its seat setting).

Episodes run on the shared episode executor (toolkit.sim.executor: a pool of processes,
`workers`, an LLM and a BlueSky per worker; this process for `workers=1`; or Ray). A failed
episode (an exception, or a worker that died) is run once more; if it fails again it is
reported (in the table's episode count, the Markdown's list of failed episodes and
episodes.jsonl), never dropped silently. The rule-based agents fly the rule set-up of the
`--dataset` manifest when one is given (its parameters and seed; the rule spec is `rest_rules`),
and every rule policy decides at the scenario's decision interval.
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from toolkit.evaluate.metrics import aggregate, table3
from toolkit.evaluate.models import DEFAULT_RULES, ROOT, EvaluationError, ModelRef, prompt_setup
from toolkit.evaluate.paired import METHOD as PAIRED_METHOD, markdown as paired_markdown, paired_comparison
from toolkit.files import write_atomic, write_json
from toolkit.sim.executor import CLOSED_LOOP_STREAM, episode_seed, run_all
from toolkit.spec.manifest import LoadedManifest, RuleSetup, read_manifest

SCENARIO_DIR = ROOT / "experiments" / "scenarios"
CAPTION = ("Safety and efficiency across scenarios and models (mean ± std, for {episodes} episodes; "
           "{seats}). Rates are NMACs/episode. L-L = NMACs between two "
           "LLM agents; L-R = NMACs between an LLM agent and a rule-based agent; All = L-L + L-R; SR = success "
           "rate of LLM agents (fraction completing without NMACs); Time = average flight time (min) of "
           "successful LLM agents. Bold: lowest NMACs (All, L-L, L-R), highest SR, and lowest Time among "
           "methods with SR >= 0.9 x SR_best for the scenario.")
CAPTION_ALL = "every agent flies the model under test, so L-R = 0"
REST_NAME = "rule-based"
ALL_AGENTS = "all"              # llm_agents: every agent of every episode flies the model


def parse_llm_agents(value: int | str) -> int | str:
    """--llm-agents: a count of at least 1, or `all`."""
    if isinstance(value, str) and value.strip().lower() == ALL_AGENTS:
        return ALL_AGENTS
    try:
        n = int(value)
    except (TypeError, ValueError):
        raise EvaluationError(f"--llm-agents must be a count or 'all' (got {value!r})") from None
    if not 1 <= n <= 1000:
        raise EvaluationError(f"--llm-agents must be between 1 and 1000, or 'all' (got {n})")
    return n


def traffic_fingerprint(plans) -> str:
    """A short hash of an episode's drawn traffic (who spawns where, when, how fast): equal for
    every model flown on the same draw, which is what makes episodes pairable."""
    import hashlib

    text = json.dumps([[p.id, p.route_id, p.config, p.spawn_time_s, p.desired_speed_mps] for p in plans])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- scenarios -----------------------------------------------------------------------------
def declared_scenarios(folder: Path = SCENARIO_DIR) -> dict[str, Path]:
    """Scenario files of the shipped folder by name (files with routes and traffic, not sim/airspace)."""
    from toolkit.spec.source import SpecError, read_yaml

    out = {}
    for f in sorted(folder.glob("*.yaml")):
        try:
            data = read_yaml(f).data
        except SpecError:
            continue
        if isinstance(data, dict) and "routes" in data and "traffic" in data:
            out[str(data.get("name", f.stem))] = f
    return out


def resolve_scenarios(names: Iterable[str], declared: dict[str, Path] | None = None,
                      base_dir: Path | None = None) -> dict[str, Path]:
    """Names (A, B, C: declared scenarios) or scenario file paths -> {name: path}."""
    declared = declared if declared is not None else declared_scenarios()
    out: dict[str, Path] = {}
    for name in names:
        if name in declared:
            out[name] = Path(declared[name])
            continue
        p = Path(name) if base_dir is None or Path(name).is_absolute() else base_dir / name
        if name.endswith((".yaml", ".yml")):
            if not p.is_file():
                raise EvaluationError(f"scenario file {name} does not exist")
            out[p.stem] = p
            continue
        raise EvaluationError(f"unknown scenario {name!r}; declared scenarios: {', '.join(declared) or 'none'} "
                              f"(or give a scenario file path)")
    if not out:
        raise EvaluationError("name at least one scenario")
    return out


# -- what a worker needs -------------------------------------------------------------------
@dataclass(frozen=True)
class ModelPlan:
    """A ModelRef reduced to what a worker process loads (picklable)."""

    label: str
    kind: str
    base: str | None
    adapter: str | None
    rules: str | None
    rewards: str
    manifest: str | None          # the training (or --dataset) manifest file (prompt setup)
    decoder: str
    dtype: str
    batch_size: int
    cache: bool = True            # LLM seats: the exact decision cache (toolkit.evaluate.cache)


@dataclass(frozen=True)
class Task:
    model: int                    # index into the plans
    scenario: str                 # name
    scenario_path: str
    scenario_overrides: tuple
    episode: int
    seed: int
    llm_agents: int | str         # a count, or ALL_AGENTS
    rest_rules: RuleSetup         # the rule-based agents
    snapshot: str | None = None
    snapshot_at: float | None = None   # the Figure 3 instant (s); None: the busiest one
    attempt: int = 1


@dataclass
class ClosedLoopResult:
    records: list[dict[str, Any]]
    stats: dict[str, dict[str, dict]]
    tables: dict[str, str]
    paired: dict[str, dict[str, dict]] = field(default_factory=dict)   # toolkit.evaluate.paired
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("error")]


class _Counting:
    """Wraps the LLM seats' policy: decisions, how many of each declared action, and policy wall
    time (and unparseable answers)."""

    def __init__(self, inner, shadow=None):
        self.inner, self.name, self.shadow = inner, inner.name, shadow
        for attr in ("decision_interval_s", "actions"):
            if hasattr(inner, attr):
                setattr(self, attr, getattr(inner, attr))
        self.decisions, self.seconds = 0, 0.0
        self.flown = dict.fromkeys(inner.actions.names, 0) if hasattr(inner, "actions") else {}

    @property
    def last_reasons(self):
        """The inner policy's rules behind its last actions, for NMAC forensics (None: it has none)."""
        return getattr(self.inner, "last_reasons", None)

    def act(self, observations):
        t0 = time.perf_counter()
        out = self.inner.act(observations)
        self.seconds += time.perf_counter() - t0
        self.decisions += len(observations)
        for a in out:
            self.flown[a] = self.flown.get(a, 0) + 1
        if self.shadow is not None:   # outside the timed part: the rules' view costs the LLM nothing
            self.shadow.record(observations, out)
        return out


_CACHE: dict[str, Any] = {}


def _init_worker(plans: tuple[ModelPlan, ...], threads: int | None) -> None:
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    if threads:
        import torch
        torch.set_num_threads(threads)
    _CACHE.clear()
    _CACHE["plans"] = plans


def _scenario(task: Task):
    from toolkit.sim import load_scenario

    key = ("scenario", task.scenario_path, task.scenario_overrides)
    if key not in _CACHE:
        _CACHE[key] = load_scenario(task.scenario_path, dict(task.scenario_overrides) or None)
    return _CACHE[key]


def _chosen_policy(plan: ModelPlan, interval: float):
    key = ("model", plan.label, interval)
    if key in _CACHE:
        return _CACHE[key]
    for k in [k for k in _CACHE if isinstance(k, tuple) and k[0] == "model"]:
        del _CACHE[k]              # one model in memory per worker
    if plan.kind == "rules":
        from toolkit.rules import load_rules
        from toolkit.sim import RulePolicy

        rules = prompt_setup(_manifest(plan)).rules
        if plan.rules:
            rules = rules.model_copy(update={"path": Path(plan.rules)})
        policy = RulePolicy(load_rules(rules.with_parameters(decision_interval_s=interval)), name=plan.label)
    else:
        from toolkit.evaluate.cache import DecisionCache
        from toolkit.evaluate.policy import LLMPolicy
        from toolkit.rewards import load_parser

        setup = prompt_setup(_manifest(plan))
        policy = LLMPolicy.load(plan.base, plan.adapter, renderer=setup.renderer(), parser=load_parser(plan.rewards),
                                decoder=plan.decoder, name=plan.label, dtype=plan.dtype, batch_size=plan.batch_size,
                                decision_interval_s=setup.rule_parameters.get("decision_interval_s"),
                                cache=DecisionCache() if plan.cache else None)
    _CACHE[key] = policy
    return policy


def _manifest(plan: ModelPlan) -> LoadedManifest | None:
    return read_manifest(plan.manifest) if plan.manifest else None


def _rest_policy(rules: RuleSetup, interval: float):
    key = ("rest", rules.model_dump_json(), interval)
    if key not in _CACHE:
        from toolkit.rules import load_rules
        from toolkit.sim import RulePolicy
        _CACHE[key] = RulePolicy(load_rules(rules.with_parameters(decision_interval_s=interval)), name=REST_NAME)
    return _CACHE[key]


def rest_setup(rules: Path, dataset: LoadedManifest | None) -> RuleSetup:
    """The rule-based agents' set-up: `rules` with the dataset's parameter overrides (those the
    spec declares) and seed, or `rules` as written when no dataset is given."""
    if dataset is None:
        return RuleSetup(path=Path(rules))
    from toolkit.spec.source import read_yaml

    data = read_yaml(rules).data
    declared = set(data.get("parameters") or {}) if isinstance(data, dict) else set()
    return RuleSetup(path=Path(rules), seed=dataset.rules.seed,
                     parameters={k: v for k, v in dataset.rules.parameters.items() if k in declared})


def _shadow(plan: ModelPlan, interval: float):
    """For an LLM: the rules it was trained on (its manifest's spec and parameters), to count
    where its actions differ from theirs; None for the rule policy."""
    if plan.kind != "llm":
        return None
    from toolkit.evaluate.per_rule import RuleShadow

    key = ("shadow", plan.label, interval)
    if key not in _CACHE:
        from toolkit.rules import load_rules

        _CACHE[key] = load_rules(prompt_setup(_manifest(plan)).rules.with_parameters(decision_interval_s=interval))
    return RuleShadow(_CACHE[key])


def run_task(task: Task) -> dict[str, Any]:
    """Fly one episode; never raises: a failure comes back as a record with `error`."""
    t0 = time.perf_counter()
    plan = _CACHE["plans"][task.model]
    base = {"model": plan.label, "scenario": task.scenario, "episode": task.episode, "seed": task.seed,
            "attempt": task.attempt, "pid": os.getpid()}
    try:
        from toolkit.sim import assign_policies, draw_agents, run_episode

        scenario = _scenario(task)
        interval = scenario.sim.decision_interval_s
        chosen = _Counting(_chosen_policy(plan, interval), _shadow(plan, interval))
        inner = chosen.inner
        cache = getattr(inner, "cache", None)
        before = cache.stats() if cache is not None else None
        if hasattr(inner, "reset_counters"):
            inner.reset_counters()
        rest = _rest_policy(task.rest_rules, interval)
        drawn = draw_agents(scenario, task.seed)
        seats = len(drawn) if task.llm_agents == ALL_AGENTS else task.llm_agents
        mapping = assign_policies([p.id for p in drawn], chosen, seats, rest, task.seed)
        llm = {a for a, p in mapping.items() if p is chosen}
        result = run_episode(scenario, task.seed, mapping)
        record = {**base, "llm_setting": task.llm_agents, "traffic": traffic_fingerprint(drawn),
                  **episode_metrics(result, llm)}
        record["nmacs"] = nmac_records(result, llm)
        record["decisions"] = chosen.decisions
        record["actions"] = chosen.flown   # the LLM seats' decisions per declared action
        record["policy_seconds"] = chosen.seconds
        record["invalid"] = inner.counters.invalid if hasattr(inner, "counters") else 0
        if chosen.shadow is not None:
            record["rule_disagreement"] = chosen.shadow.as_dict()
        if cache is not None:
            after = cache.stats()
            record["cache_lookups"] = after["lookups"] - before["lookups"]
            record["cache_hits"] = after["hits"] - before["hits"]
        record["wall_s"] = time.perf_counter() - t0
        if task.snapshot:
            try:   # a figure that fails to draw must not fail (and re-fly) the episode
                snapshot(result, scenario, llm, plan.label, task.snapshot, task.episode, record, task.snapshot_at)
            except Exception as exc:  # noqa: BLE001
                record["snapshot_error"] = f"{type(exc).__name__}: {exc}"
        return record
    except Exception as exc:  # noqa: BLE001 - reported, retried by the caller
        return {**base, "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=8),
                "wall_s": time.perf_counter() - t0}


def episode_metrics(result, llm: set[str]) -> dict[str, Any]:
    """Table 3's per-episode quantities from an EpisodeResult and the LLM agents' ids."""
    ll = lr = rr = 0
    for e in result.nmacs:
        k = sum(a in llm for a in e.agents)
        ll, lr, rr = ll + (k == 2), lr + (k == 1), rr + (k == 0)
    outs = [result.outcomes[a] for a in sorted(llm)]
    ok = [o for o in outs if o.completed and not o.had_nmac]
    return {"agents": len(result.outcomes), "llm_agents": len(outs), "llm_ids": sorted(llm),
            "nmac_all": ll + lr, "nmac_ll": ll, "nmac_lr": lr, "nmac_rr": rr, "nmac_total": len(result.nmacs),
            "llm_completed": sum(o.completed for o in outs), "llm_had_nmac": sum(o.had_nmac for o in outs),
            "llm_successes": len(ok), "success_rate": len(ok) / len(outs) if outs else None,
            "mean_flight_time_s": float(np.mean([o.flight_time_s for o in ok])) if ok else None,
            "sim_time_s": result.sim_time_s, "ended_by": result.ended_by}


def nmac_records(result, llm: set[str]) -> list[dict[str, Any]]:
    """Every NMAC of the episode with its forensics, each side labelled LLM or rule-based."""
    return [{**e.to_dict(), "seats": ["llm" if a in llm else "rule" for a in e.agents]} for e in result.nmacs]


def snapshot(result, scenario, llm: set[str], label: str, path, episode: int, metrics: dict,
             at_s: float | None = None) -> float:
    """Figure 3: the traffic at one instant (toolkit.sim.plot), rule-based agents green, LLM agents
    pink, the title naming the scenario and the episode and the episode's NMACs as Table 3 counts
    them (All = L-L + L-R; R-R apart). Returns the instant."""
    from toolkit.sim.plot import busiest_instant, plot_episode

    llm_name, rest_name = f"LLM agents ({label})", f"{REST_NAME} agents"
    group = {a: llm_name if a in llm else rest_name for a in result.outcomes}
    at = busiest_instant(result) if at_s is None else float(at_s)
    title = (f"Scenario {scenario.name}, episode {episode}, t = {at:.0f} s: NMACs in the episode "
             f"All {metrics['nmac_all']} (L-L {metrics['nmac_ll']}, L-R {metrics['nmac_lr']}), "
             f"R-R {metrics['nmac_rr']}")
    plot_episode(result, scenario, path, order=[rest_name, llm_name], at_s=at, group=group, title=title)
    return at


def _identity(t: Task) -> dict:
    return {"scenario": t.scenario, "episode": t.episode, "seed": t.seed, "model_index": t.model}


# -- the command -----------------------------------------------------------------------------
def plan_models(models: list[ModelRef], decoder: str, dtype: str = "auto", batch_size: int = 64,
                fallback_manifest: LoadedManifest | None = None, cache: bool = True) -> tuple[ModelPlan, ...]:
    plans = []
    for m in models:
        manifest = m.manifest or fallback_manifest
        plans.append(ModelPlan(m.label, m.kind, m.base, str(m.adapter) if m.adapter else None,
                               str(m.rules) if m.rules else None, str(m.rewards),
                               str(manifest.file) if manifest else None, decoder, dtype, batch_size, cache))
    return tuple(plans)


def check_inputs(models: list[ModelRef], scenarios: dict[str, Path], overrides: dict[str, Any], episodes: int,
                 llm_agents: int, seed: int, fallback_manifest: LoadedManifest | None, decoder: str = "score",
                 rest_rules: Path = DEFAULT_RULES) -> dict[str, Any]:
    """Everything that can be wrong, before the first episode: scenario files, agent counts,
    prompt setups, parsers (each must read back every declared action's response), decision
    intervals, and the vocabularies (every model's rule spec declares the actions the
    rule-based agents' spec declares). Returns the loaded scenarios."""
    from toolkit.rewards import load_parser
    from toolkit.sim import draw_agents, load_scenario
    from toolkit.spec.actions import check_vocabulary
    from toolkit.spec.rules import load_rulespec

    from toolkit.evaluate.policy import DECODERS

    if decoder not in DECODERS:
        raise EvaluationError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}")
    if episodes < 1:
        raise EvaluationError(f"--episodes must be at least 1 (got {episodes})")
    llm_agents = parse_llm_agents(llm_agents)
    loaded = {name: load_scenario(path, overrides or None) for name, path in scenarios.items()}
    for name, scen in loaded.items():
        for e in range(episodes):
            n = len(draw_agents(scen, episode_seed(seed, e, CLOSED_LOOP_STREAM)))
            if llm_agents != ALL_AGENTS and n < llm_agents:
                raise EvaluationError(f"scenario {name} episode {e} has {n} agents, fewer than the "
                                      f"{llm_agents} LLM agents asked for (--llm-agents)")
    rest_actions = load_rulespec(rest_rules).actions
    for m in models:
        if m.kind != "llm":
            if m.rules is not None:
                check_vocabulary(rest_actions, load_rulespec(m.rules).actions, f"{m.label} among the rule-based agents")
            continue
        setup = prompt_setup(m.manifest or fallback_manifest)
        renderer = setup.renderer()
        renderer.check_responses(load_parser(m.rewards))
        check_vocabulary(rest_actions, renderer.actions, f"{m.label} among the rule-based agents")
        want = setup.rule_parameters.get("decision_interval_s")
        for name, scen in loaded.items():
            if want is not None and abs(float(want) - scen.sim.decision_interval_s) > 1e-9:
                raise EvaluationError(f"{m.label} was trained with decisions every {want:g} s, but scenario {name} "
                                      f"decides every {scen.sim.decision_interval_s:g} s")
    return loaded


def evaluate_closed_loop(models: list[ModelRef], scenarios: dict[str, Path], episodes: int = 10,
                         llm_agents: int | str = 10, decoder: str = "score", workers: int = 1, seed: int = 0,
                         out: Path | None = None, overrides: dict[str, Any] | None = None,
                         rest_rules: Path = DEFAULT_RULES, fallback_manifest: LoadedManifest | None = None,
                         snapshots: bool = True, snapshot_at: float | None = None, threads: int | None = None, dtype: str = "auto",
                         batch_size: int = 64, retries: int = 1, progress: Callable[[dict], None] | None = None,
                         worker: Callable[[Task], dict] = run_task, executor: str = "process",
                         address: str | None = None, cache: bool = True) -> ClosedLoopResult:
    check_inputs(models, scenarios, overrides or {}, episodes, llm_agents, seed, fallback_manifest, decoder,
                 rest_rules)
    llm_agents = parse_llm_agents(llm_agents)
    plans = plan_models(models, decoder, dtype, batch_size, fallback_manifest, cache)
    out = Path(out) if out is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    ov = tuple(sorted((overrides or {}).items()))
    rest = rest_setup(rest_rules, fallback_manifest)
    tasks = [Task(k, name, str(path), ov, e, episode_seed(seed, e, CLOSED_LOOP_STREAM), llm_agents, rest,
                  str(out / f"snapshot_{name}_{_safe(plans[k].label)}.png") if snapshots and out and e == 0 else None,
                  snapshot_at)
             for k in range(len(plans)) for name, path in scenarios.items() for e in range(episodes)]
    t0 = time.perf_counter()
    records = run_all(tasks, worker, workers, retries, init=_init_worker, initargs=(plans, threads), progress=progress,
                      executor=executor, address=address, identity=_identity)
    wall = time.perf_counter() - t0
    for r, t in zip(records, tasks):
        r.setdefault("model", plans[t.model].label)
    stats: dict[str, dict[str, dict]] = {}
    for name in scenarios:
        stats[name] = {}
        for p in plans:
            mine = [r for r in records if r["scenario"] == name and r["model"] == p.label]
            stats[name][p.label] = {**aggregate(mine), **llm_summary(mine)}
    seats = CAPTION_ALL if llm_agents == ALL_AGENTS else f"{llm_agents} LLM agents per episode, the rest rule-based"
    tables = table3(stats, CAPTION.format(episodes=episodes, seats=seats))
    paired = paired_comparison(records, [p.label for p in plans], {p.label: llm_agents for p in plans}, seed)
    failed = [r for r in records if r.get("error")]
    if failed:
        tables["md"] += "\nFailed episodes (after a retry; left out of the means above):\n\n" + "".join(
            f"- {r['model']} / {r['scenario']} / episode {r['episode']} (seed {r['seed']}): {r['error']}\n"
            for r in failed)
    tables["md"] += llm_notes(stats)
    tables["md"] += paired_markdown(paired)
    result = ClosedLoopResult(records, stats, tables, paired)
    if out is not None:
        for ext in ("md", "csv", "tex"):
            result.files[ext] = out / f"table3.{ext}"
            write_atomic(result.files[ext], tables[ext])
        result.files["episodes"] = out / "episodes.jsonl"
        write_atomic(result.files["episodes"], "".join(json.dumps(r, default=str) + "\n" for r in records))
        result.files["json"] = out / "closed_loop.json"
        write_json(result.files["json"], {"models": [asdict(p) | {"manifest": bool(p.manifest)} for p in plans],
                                          "scenarios": {k: str(v) for k, v in scenarios.items()},
                                          "overrides": dict(ov), "episodes": episodes, "llm_agents": llm_agents,
                                          "decoder": decoder, "seed": seed, "workers": workers, "wall_s": wall,
                                          "stats": stats, "paired": paired, "paired_method": PAIRED_METHOD})
        for t in tasks:
            if t.snapshot and Path(t.snapshot).is_file():
                result.files[f"snapshot {t.scenario} {plans[t.model].label}"] = Path(t.snapshot)
    return result


def llm_summary(records: list[dict]) -> dict[str, Any]:
    """LLM seats over completed episodes: the decision cache's hit rate and, per deciding rule,
    how often the LLM's action differed from the rules' (empty for the rule policy)."""
    ok = [r for r in records if not r.get("error") and "rule_disagreement" in r]
    if not ok:
        return {}
    from toolkit.evaluate.per_rule import merge_disagreements

    lookups = sum(r.get("cache_lookups", 0) for r in ok)
    hits = sum(r.get("cache_hits", 0) for r in ok)
    return {"cache": {"lookups": lookups, "hits": hits, "hit_rate": hits / lookups if lookups else None},
            "rule_disagreement": merge_disagreements(ok)}


def llm_notes(stats: dict[str, dict[str, dict]]) -> str:
    """Markdown lines under Table 3: cache hit rate and the rules the LLM departs from."""
    lines = []
    for scen, by in stats.items():
        for m, st in by.items():
            if "rule_disagreement" not in st:
                continue
            c = st["cache"]
            rate = "off" if not c["lookups"] else f"{100 * c['hit_rate']:.1f}% of {c['lookups']} decisions"
            per = ", ".join(f"{rule} {g['differed']}/{g['decisions']}" for rule, g in st["rule_disagreement"].items())
            lines.append(f"- {scen} / {m}: decision cache hits {rate}; differed from the rules by rule: {per or '-'}")
    return ("\nLLM seats (decision cache; actions that differ from the rules' decision, per deciding rule):\n\n"
            + "\n".join(lines) + "\n") if lines else ""


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def report(result: ClosedLoopResult) -> str:
    lines = [result.tables["md"].rstrip()]
    if result.files:
        lines.append("")
        lines += [f"wrote {p}" for p in result.files.values()]
    return "\n".join(lines)


def print_progress(record: dict) -> None:
    if record.get("error"):
        msg = f"FAILED after {record.get('attempts')} attempts: {record['error']}"
    else:
        msg = (f"NMACs {record['nmac_all']} (L-L {record['nmac_ll']}, L-R {record['nmac_lr']}), "
               f"SR {record['success_rate']:.2f}, {record['sim_time_s']:.0f} s simulated in {record['wall_s']:.1f} s")
    print(f"  {record.get('model')} {record['scenario']} episode {record['episode']}: {msg}", file=sys.stderr,
          flush=True)


__all__ = ["ALL_AGENTS", "ClosedLoopResult", "ModelPlan", "Task", "declared_scenarios", "episode_metrics", "episode_seed",
           "evaluate_closed_loop", "parse_llm_agents", "report", "resolve_scenarios", "run_all", "run_task", "snapshot", "traffic_fingerprint"]
