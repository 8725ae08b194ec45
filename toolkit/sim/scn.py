"""A BlueSky scenario file (.scn) that replays an episode in the BlueSky GUI.

It holds the episode's own stack commands with their sim times: the waypoints (DEFWPT),
every spawn (CRE + ADDWPT, the lines the loop itself ran), every applied speed target
(SPD, only when it changes), every altitude target (ALT) and every exit (DEL). Stock BlueSky does not know the
toolkit's per-configuration performance limits, so a replay flies AMZN's stock
envelope: targets above 44 m/s are capped there and speed ramps at 3.5 m/s^2 instead of
the configuration's acceleration; routes, spawn times and speed targets are the episode's.
"""

from __future__ import annotations

from toolkit.sim.commands import spawn_commands, speed_command, waypoint_commands
from toolkit.sim.episode import EpisodeResult
from toolkit.sim.session import setup_commands
from toolkit.spec.scenario import FT, Scenario


def _stamp(t: float) -> str:
    h, rem = divmod(t, 3600)
    m, s = divmod(rem, 60)
    return f"{int(h):02d}:{int(m):02d}:{s:05.2f}>"


def scn_lines(result: EpisodeResult, scenario: Scenario) -> list[str]:
    timed: list[tuple[float, int, str]] = []   # (time, order, command): stable within a time
    for line in setup_commands(scenario.sim.dt_s) + waypoint_commands(scenario):
        timed.append((0.0, len(timed), line))
    for plan in result.plans:
        for line in spawn_commands(plan, scenario):
            timed.append((plan.spawn_time_s, len(timed), line))
    last: dict[str, str] = {}
    for t, agent, tas, alt in result.speed_commands:
        line = speed_command(agent, tas, alt)
        if last.get(agent) != line:
            timed.append((t, len(timed), line))
            last[agent] = line
    for t, agent, alt in result.altitude_commands:
        timed.append((t, len(timed), f"ALT {agent} {alt / FT:.1f}"))
    for out in result.outcomes.values():
        if out.completed or out.removed:
            timed.append((out.exit_time_s, len(timed), f"DEL {out.id}"))
    timed.sort()
    head = [f"# Replay of scenario {scenario.name!r} seed {result.seed} (digest {scenario.digest[:12]}), "
            f"{len(result.plans)} drones, {len(result.nmacs)} NMACs.",
            "# Stock BlueSky envelopes apply: speeds above 44 m/s are capped, speed ramps at 3.5 m/s^2.",
            "# Load in the BlueSky GUI with IC <this file>."]
    return head + [_stamp(t) + line for t, _, line in timed]


def write_scn(result: EpisodeResult, scenario: Scenario, path) -> None:
    from toolkit.files import write_atomic

    write_atomic(path, "\n".join(scn_lines(result, scenario)) + "\n")
