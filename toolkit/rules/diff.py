"""`rules diff OLD NEW`: a semantic diff of two rule specs, decided by z3.

Both specs are encoded over one observation domain (toolkit.rules.smt), and for each pair
(old action, new action) with old != new the solver is asked whether some observation gets the
old action from OLD and the new one from NEW. The actions range over the union of the two
vocabularies and "(none)" (no rule decides: a gap, or an overlap under UNIQUE), so an action
one spec cannot take is a difference, not an error. Every witness is decided again by both
specs' native engines. Beside the decisions, the declared changes by name: parameters (the
values in force, after `--set`), features, rules and overrides (condition, action, position),
the hit policy and the action set.
"""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import asdict, dataclass, field

import z3

from toolkit.rules.analysis import TIMEOUT_S, Session, changes
from toolkit.rules.engine import Engine

NONE = "(none)"  # no rule decides


@dataclass
class Difference:
    old_action: str
    new_action: str
    witness: dict
    changes: list[str]
    old_rule: str | None
    old_override: str | None
    new_rule: str | None
    new_override: str | None
    old_predicates: list[str] = field(default_factory=list)  # the region, in OLD's atomic predicates
    new_predicates: list[str] = field(default_factory=list)
    parting: list[str] = field(default_factory=list)  # the predicates of both whose truth differs on the witness


@dataclass
class Change:
    kind: str   # parameter | feature | rule | override | hit_policy | actions
    name: str
    old: str | None
    new: str | None


@dataclass
class DiffReport:
    differences: list[Difference]
    changes: list[Change]
    unknown: list[str]  # the pairs the solver could not settle
    seconds: float

    @property
    def exit_code(self) -> int:
        """0 the specs decide every observation alike; 1 some decision differs; 3 not proved."""
        return 1 if self.differences else 3 if self.unknown else 0


def _final(spec, domain) -> z3.ExprRef:
    d = spec.dec
    return z3.If(d.decided, d.action, domain.string(NONE))


def diff(old: Engine, new: Engine, timeout: float = TIMEOUT_S) -> DiffReport:
    start = time.monotonic()
    session = Session([old, new], timeout)
    a, b = session.specs
    before, after = _final(a, session.domain), _final(b, session.domain)
    actions = list(dict.fromkeys([*old.compiled.actions.names, *new.compiled.actions.names, NONE]))
    found, unknown = [], []
    for x in actions:
        for y in actions:
            if x == y:
                continue
            query = [before == session.domain.string(x), after == session.domain.string(y)]
            out = session.ask(*query, share=1 / (len(actions) ** 2))
            if out.status == "unknown":
                unknown.append(f"{x} -> {y}: {out.reason}")
            elif out.status == "sat":
                obs, (ra, rb) = session.witness(query, out.model)
                found.append(Difference(x, y, obs, changes(session.base, obs), ra.rule_id, ra.override_id,
                                        rb.rule_id, rb.override_id, a.predicates(ra), b.predicates(rb),
                                        _parting(a, ra, b, rb)))
    return DiffReport(found, spec_changes(old, new), unknown, time.monotonic() - start)


MARK = {True: "T", False: "F", None: "-"}


def _parting(a, ra, b, rb) -> list[str]:
    """The atomic predicates of the rules both specs have (by text) that the two evaluate
    differently on the witness: where a changed parameter or feature moves a boundary (the
    overrides' predicates on `action` only follow the decision)."""
    new_truth = {atom.text: t for atom, t in zip(b.atoms, rb.truth)}
    return [f"{atom.text}: {MARK[t]} -> {MARK[new_truth[atom.text]]}" for atom, t in zip(a.atoms, ra.truth)
            if not atom.override and atom.text in new_truth and new_truth[atom.text] != t]


def spec_changes(old: Engine, new: Engine) -> list[Change]:
    """What the two specs declare differently, by name."""
    out: list[Change] = []
    so, sn = old.spec, new.spec
    if so.hit_policy != sn.hit_policy:
        out.append(Change("hit_policy", "hit_policy", so.hit_policy, sn.hit_policy))
    if so.actions != sn.actions:
        out.append(Change("actions", "actions", ", ".join(so.actions), ", ".join(sn.actions)))
    for name in dict.fromkeys([*old.parameters, *new.parameters]):
        p, q = old.parameters.get(name), new.parameters.get(name)
        if p != q:
            out.append(Change("parameter", name, None if p is None else f"{p:g}", None if q is None else f"{q:g}"))
    fo, fn = old.compiled.features, new.compiled.features
    for name in dict.fromkeys([*fo, *fn]):
        p, q = (f.text if f else None for f in (fo.get(name), fn.get(name)))
        if p != q:
            out.append(Change("feature", name, p, q))
    for kind, xs, ys in (("rule", old.compiled.rules, new.compiled.rules),
                         ("override", old.compiled.overrides, new.compiled.overrides)):
        pos_x = {r.id: k for k, (r, _) in enumerate(xs)}
        pos_y = {r.id: k for k, (r, _) in enumerate(ys)}
        by_x, by_y = {r.id: (r, e) for r, e in xs}, {r.id: (r, e) for r, e in ys}
        for rid in dict.fromkeys([*pos_x, *pos_y]):
            if rid not in by_y or rid not in by_x:
                out.append(Change(kind, rid, _rule_text(by_x.get(rid)), _rule_text(by_y.get(rid))))
                continue
            if _rule_text(by_x[rid]) != _rule_text(by_y[rid]):
                out.append(Change(kind, rid, _rule_text(by_x[rid]), _rule_text(by_y[rid])))
            if _rank(pos_x, rid, pos_y) != _rank(pos_y, rid, pos_x):
                out.append(Change(kind, f"{rid} (position)", str(pos_x[rid] + 1), str(pos_y[rid] + 1)))
    return out


def _rule_text(pair) -> str | None:
    return None if pair is None else f"{pair[1].text} => {pair[0].then}"


def _rank(pos: dict, rid: str, other: dict) -> int:
    """A rule's place among the rules both specs have: a rule added before it moves nothing."""
    return sum(1 for r, k in pos.items() if r in other and k < pos[rid])


def render(report: DiffReport, fmt: str, old_name: str, new_name: str) -> str:
    if fmt == "json":
        return json.dumps({"old": old_name, "new": new_name, "same": report.exit_code == 0,
                           "differences": [asdict(d) for d in report.differences],
                           "changes": [asdict(c) for c in report.changes], "unknown": report.unknown},
                          indent=2) + "\n"
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["kind", "name", "old", "new", "old_decided_by", "new_decided_by", "witness"])
        for d in report.differences:
            w.writerow(["decision", "", d.old_action, d.new_action, _by(d.old_rule, d.old_override),
                        _by(d.new_rule, d.new_override), "; ".join(d.changes)])
        for c in report.changes:
            w.writerow([c.kind, c.name, c.old or "", c.new or "", "", "", ""])
        for u in report.unknown:
            w.writerow(["unknown", u, "", "", "", "", ""])
        return buf.getvalue()
    lines = [f"# rules diff: {old_name} -> {new_name}", ""]
    if report.differences:
        lines += ["## Decisions that differ", "",
                  "| old action | new action | old decided by | new decided by | witness (changes from the default) |",
                  "|---|---|---|---|---|"]
        lines += [f"| {d.old_action} | {d.new_action} | {_by(d.old_rule, d.old_override)} | "
                  f"{_by(d.new_rule, d.new_override)} | {', '.join(d.changes)} |" for d in report.differences]
        lines += ["", "Where they part (predicates of both, old -> new truth on the witness; T, F, - missing;"
                      " the JSON format lists every predicate that holds):", ""]
        lines += [f"- {d.old_action} -> {d.new_action}: "
                  + ("; ".join(f"`{p}`" for p in d.parting) or "the same predicates, decided by other rules")
                  for d in report.differences]
    else:
        lines.append("No observation is decided differently." if not report.unknown else
                     "No difference found, but not proved:")
    lines += [f"- unknown: {u}" for u in report.unknown]
    if report.changes:
        lines += ["", "## Declared changes", "", "| kind | name | old | new |", "|---|---|---|---|"]
        lines += [f"| {c.kind} | {c.name} | {_cell(c.old)} | {_cell(c.new)} |" for c in report.changes]
    return "\n".join(lines) + "\n"


def _by(rule: str | None, override: str | None) -> str:
    return (rule or NONE) + (f" (overridden by {override})" if override else "")


def _cell(text: str | None) -> str:
    return "(absent)" if text is None else f"`{text}`".replace("|", "\\|")


__all__ = ["diff", "render", "DiffReport", "Difference", "Change", "NONE"]
