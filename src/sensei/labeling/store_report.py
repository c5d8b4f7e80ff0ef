"""What ``sensei annotate --report`` and distill's messages tell about a label store: counts, labels,
position bias, view agreement, why pairs ended invalid, tokens and cost.

Read from the store's SQLite connection (the tables of :data:`sensei.labeling.store.SCHEMA`); a request
whose error is :data:`UNPARSEABLE` was answered but its reply gave no answer, one marked :data:`REASKED`
was such a reply whose pair was put back to pending to be asked again.
"""

from __future__ import annotations

import json
import sqlite3

#: A request row whose error is this was answered but the reply could not be parsed.
UNPARSEABLE = "unparseable"
#: An unparseable reply whose pair was reopened (``--reask-unparseable``, or a stop on unparseable replies).
REASKED = "unparseable, re-asked"


def job_report(db: sqlite3.Connection, meta: dict[str, str], counts: dict[str, int],
               models: dict[str, str]) -> dict:
    """Counts, labels, position bias, agreement, why pairs are invalid, tokens and cost of the job."""
    labels = dict(db.execute("SELECT label, COUNT(*) FROM pairs WHERE status = 'done' GROUP BY label"))
    answers = dict(db.execute("SELECT answer, COUNT(*) FROM requests WHERE answer IS NOT NULL GROUP BY answer"))
    first, second = answers.get(0, 0), answers.get(1, 0)
    req = db.execute(
        "SELECT COUNT(*), COALESCE(SUM(prompt_tokens), 0), COALESCE(SUM(completion_tokens), 0),"
        " COALESCE(SUM(cost), 0), COALESCE(SUM(attempts), 0),"
        " SUM(error IN (?, ?)), SUM(error IS NOT NULL AND error NOT IN (?, ?)) FROM requests",
        (UNPARSEABLE, REASKED, UNPARSEABLE, REASKED)).fetchone()
    # Invalid pairs without an unparseable reply were closed because their views disagreed.
    disagree = db.execute(
        "SELECT COUNT(*) FROM pairs p WHERE status = 'invalid' AND NOT EXISTS"
        " (SELECT 1 FROM requests r WHERE r.pair_id = p.id AND r.error = ?)", (UNPARSEABLE,)).fetchone()[0]
    sample = db.execute("SELECT raw FROM requests WHERE error IN (?, ?) AND raw != '' ORDER BY id LIMIT 1",
                        (UNPARSEABLE, REASKED)).fetchone()
    views = json.loads(meta.get("views", '["main"]'))
    multi_view_closed = counts["done"] + disagree
    return {
        "pairs": counts,
        "labels": {str(k): v for k, v in sorted(labels.items(), key=lambda kv: str(kv[0]))},
        "answers_as_presented": {str(k): v for k, v in sorted(answers.items(), key=lambda kv: str(kv[0]))},
        "first_share": first / (first + second) if first + second else None,
        "second_share": second / (first + second) if first + second else None,
        "requests": req[0], "prompt_tokens": req[1], "completion_tokens": req[2], "cost": req[3],
        "retries": req[4] - req[0], "unparseable": req[5] or 0, "failed": req[6] or 0,
        "unparseable_pairs": counts["invalid"] - disagree, "disagreeing_pairs": disagree,
        "unparseable_sample": sample[0] if sample else None,
        "view_agreement": (counts["done"] / multi_view_closed if len(views) > 1 and multi_view_closed else None),
        "by_model": cost_by_model(db, meta, views, models),
        "meta": meta,
    }


def cost_by_model(db: sqlite3.Connection, meta: dict[str, str], views: list[str],
                  models: dict[str, str]) -> dict[str, dict[str, float]]:
    """Requests, tokens and USD per model; the context question is the first view's model's."""
    out: dict[str, dict[str, float]] = {}
    for view, n, prompt_tokens, completion_tokens, cost in db.execute(
            "SELECT view, COUNT(*), COALESCE(SUM(prompt_tokens), 0), COALESCE(SUM(completion_tokens), 0),"
            " COALESCE(SUM(cost), 0) FROM requests GROUP BY view"):
        row = out.setdefault(models.get(view, view), {"requests": 0, "prompt_tokens": 0,
                                                      "completion_tokens": 0, "cost": 0.0})
        row["requests"] += n
        row["prompt_tokens"] += prompt_tokens
        row["completion_tokens"] += completion_tokens
        row["cost"] += cost
    if "context_cost" in meta and views:
        first = models.get(views[0], views[0])
        row = out.setdefault(first, {"requests": 0, "prompt_tokens": 0, "completion_tokens": 0, "cost": 0.0})
        row["cost"] += float(meta["context_cost"])
    return out


def invalid_summary(report: dict) -> str:
    """``"3 done, 40 invalid (40 with a reply that did not parse, 0 where the views disagreed), 0 pending"``."""
    pairs = report["pairs"]
    return (f"{pairs['done']} done, {pairs['invalid']} invalid ({report['unparseable_pairs']} with a reply that "
            f"did not parse, {report['disagreeing_pairs']} where the views disagreed), {pairs['pending']} pending")
