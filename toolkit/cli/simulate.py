"""`toolkit simulate`: fly one scenario episode in BlueSky and report NMACs, completion and flight times."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from toolkit.cli import app
from toolkit.cli.common import Param, Set, friendly, output_path, rule_parameters
from toolkit.shipped import shipped
from toolkit.spec.source import parse_overrides

DEFAULT_RULES = shipped("rulespecs", "deconfliction.yaml")


@app.command()
@friendly
def simulate(scenario: Path = typer.Argument(..., help="scenario YAML, e.g. experiments/scenarios/A.yaml"),
             seed: int = typer.Option(0, min=0, max=2**63 - 1,
                                      help="draws the episode's routes, spawns, configurations, speeds"),
             policy: Optional[Path] = typer.Option(None, help="rule spec flying every drone (default: the "
                                                   "shipped rulespecs/deconfliction.yaml)"),
             constant_speed: bool = typer.Option(False, "--constant-speed",
                                                 help="fly the no-deconfliction baseline instead of rules"),
             set_: Optional[list[str]] = Set,
             param: Optional[list[str]] = Param,
             plot: Optional[Path] = typer.Option(None, help="write a Figure 3-style snapshot PNG"),
             at: Optional[float] = typer.Option(None, "--at", min=0, max=86400,
                                                help="the snapshot's instant in seconds [default: the one with "
                                                     "the most drones in the air]"),
             scn: Optional[Path] = typer.Option(None, help="write a BlueSky .scn that replays the episode"),
             out: Optional[Path] = typer.Option(None, help="write the full result (outcomes, NMACs, tracks) as JSON")):
    """Simulate one episode. --set overrides scenario values (traffic.per_route=3, sim.dt_s=0.5,
    agents.X.max_speed_mps=40); --param overrides rule parameters (safe_distance_m=800)."""
    from toolkit.files import write_atomic
    from toolkit.sim import ConstantSpeedPolicy, load_scenario, rule_policy, run_episode

    if constant_speed and policy:
        raise ValueError("give --policy or --constant-speed, not both")
    if constant_speed and param:
        raise ValueError("--param sets rule parameters; --constant-speed flies no rules")
    for path in (plot, scn, out):
        output_path(path)
    scen = load_scenario(scenario, parse_overrides(set_, scenario))
    rules = policy or DEFAULT_RULES
    pol = ConstantSpeedPolicy() if constant_speed else \
        rule_policy(rules, scen.sim.decision_interval_s, rule_parameters(param, rules), seed=seed)
    result = run_episode(scen, seed, pol)
    typer.echo(report(result.summary()))
    if plot:
        from toolkit.sim.plot import plot_episode
        plot_episode(result, scen, plot, at_s=at)
    if scn:
        from toolkit.sim.scn import write_scn
        write_scn(result, scen, scn)
    if out:
        write_atomic(out, result.to_json() + "\n")


def report(summary: dict) -> str:
    lines = [f"{summary['scenario']} seed {summary['seed']}: {summary['agents']} drones, "
             f"{summary['completed']} completed, {summary['nmacs']} NMACs, "
             f"{summary['sim_time_s']:.0f} s simulated ({summary['ended_by']})"]
    for name, p in summary["policies"].items():
        t = p["mean_flight_time_s"]
        lines.append(f"  {name}: {p['agents']} drones, {p['completed']} completed, {p['had_nmac']} had an NMAC, "
                     f"success rate {p['success_rate']:.2f}, mean flight time of successful "
                     f"{'-' if t is None else f'{t:.0f} s'}")
    return "\n".join(lines)
