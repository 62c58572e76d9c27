"""The depth evaluation's tables: the summary, wins against the priors, flat metrics, findings."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from labkit.depth import metrics as mt

# --------------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------------

PRIORS = ("constant", "ramp")
#: the alignment that matches each output kind (documented in the module docstring)
NATIVE_ALIGNMENT = {
    "relative_disparity": "lsq_disparity",
    "relative_depth": "lsq_depth",
    "metric_depth": "median",
}
#: the rows of summary.csv / wins.csv that pool datasets
ALL, SENSOR, DATASETS_MEAN = "all", "sensor", "datasets_mean"



def _kinds(models: list[str], kinds: dict[str, str]) -> dict[str, str]:
    """Each model's output kind (``kinds``: by model name), the priors' beside them."""
    out = {m: kinds.get(m, "relative_depth") for m in models}
    out.update({p: "relative_depth" for p in PRIORS})
    return out


def summarise(per_image, rendered: dict[str, bool], kinds: dict[str, str] | None = None):
    """Means over images (``value``), their std and ``n_images`` per dataset, model,
    alignment and metric; ``dataset`` ``all`` pools every image, ``sensor`` the images of
    real sensors (not ``rendered``), ``datasets_mean`` is the mean of the dataset means.
    With ``kinds`` (model -> output kind): ``output_kind`` and ``native`` columns
    (:data:`NATIVE_ALIGNMENT`)."""
    import pandas as pd

    keys = ["model", "alignment", "metric"]
    t = per_image
    sensor = t[~t["dataset"].map(lambda d: bool(rendered.get(d, False)))]
    parts = []
    for label, part, by in ((None, t, ["dataset"]), (ALL, t, []), (SENSOR, sensor, [])):
        if not len(part):
            continue
        g = part.groupby(by + keys, sort=False)["value"].agg(["mean", "std", "count"])
        g = g.reset_index()
        if label is not None:
            g.insert(0, "dataset", label)
        parts.append(g)
    per_ds = parts[0]
    macro = per_ds.groupby(keys, sort=False)["mean"].agg(["mean", "std", "count"]).reset_index()
    macro.insert(0, "dataset", DATASETS_MEAN)
    out = pd.concat([*parts, macro], ignore_index=True)
    out = out.rename(columns={"mean": "value", "count": "n_images"})
    if kinds is not None:
        out["output_kind"] = out["model"].map(kinds)
        out["native"] = out["output_kind"].map(NATIVE_ALIGNMENT) == out["alignment"]
    return out


def win_table(per_image, rendered: dict[str, bool], metric: str = "abs_rel"):
    """Paired win fraction of every model against every prior, per dataset, alignment and
    over ``all`` / ``sensor`` images: ``value`` (fraction), ``wins``, ``n_images``."""
    import pandas as pd

    t = per_image[per_image["metric"] == metric]
    wide = t.pivot_table(
        index=["dataset", "image", "alignment"], columns="model", values="value", aggfunc="first"
    ).reset_index()
    models = [m for m in t["model"].unique() if m not in PRIORS]
    groups = [(d, wide[wide["dataset"] == d]) for d in wide["dataset"].unique()]
    groups.append((ALL, wide))
    is_rendered = wide["dataset"].map(lambda d: bool(rendered.get(d, False)))
    groups.append((SENSOR, wide[~is_rendered]))
    rows = []
    for label, part in groups:
        for (method, sub), model, prior in itertools.product(
            part.groupby("alignment", sort=False), models, PRIORS
        ):
            if model not in sub or prior not in sub or not len(sub):
                continue
            frac, wins, n = mt.paired_win_fraction(sub[model], sub[prior])
            if n:
                rows.append(
                    {
                        "dataset": label,
                        "model": model,
                        "prior": prior,
                        "alignment": method,
                        "metric": f"win_fraction_{metric}",
                        "value": frac,
                        "wins": wins,
                        "n_images": n,
                    }
                )
    return pd.DataFrame(
        rows,
        columns=["dataset", "model", "prior", "alignment", "metric", "value", "wins", "n_images"],
    )


def flat_metrics(summary, wins, headline: tuple[str, str, str]) -> dict[str, Any]:
    """``metrics.json``'s numbers: over all images, ``abs_rel`` and ``delta1`` of every
    model and prior per alignment (``abs_rel_<model>_<alignment>``), every win fraction
    (``win_<model>_vs_<prior>_<alignment>``); per dataset the headline model's and prior's
    ``abs_rel`` and win fraction in the headline alignment; the headline's margin
    ``abs_rel_gain_<model>_vs_<prior>_<alignment>`` (prior minus model: > 0 means the model
    beats the prior on the mean); image counts."""
    model, prior, method = headline
    out: dict[str, Any] = {}
    s_all = summary[summary["dataset"] == ALL]
    for r in s_all[s_all["metric"].isin(["abs_rel", "delta1"])].itertuples():
        out[f"{r.metric}_{r.model}_{r.alignment}"] = float(r.value)
    for r in wins[wins["dataset"] == ALL].itertuples():
        out[f"win_{r.model}_vs_{r.prior}_{r.alignment}"] = float(r.value)
    a, b = out.get(f"abs_rel_{model}_{method}"), out.get(f"abs_rel_{prior}_{method}")
    if a is not None and b is not None:
        out[f"abs_rel_gain_{model}_vs_{prior}_{method}"] = b - a
    per_ds = summary[~summary["dataset"].isin([ALL, SENSOR, DATASETS_MEAN])]
    sel = per_ds[
        (per_ds["metric"] == "abs_rel")
        & (per_ds["alignment"] == method)
        & per_ds["model"].isin([model, prior])
    ]
    for r in sel.itertuples():
        out[f"abs_rel_{r.model}_{method}_{r.dataset}"] = float(r.value)
    w = wins[(wins["model"] == model) & (wins["prior"] == prior) & (wins["alignment"] == method)]
    for r in w.itertuples():
        if r.dataset not in (ALL,):
            out[f"win_{model}_vs_{prior}_{method}_{r.dataset}"] = float(r.value)
    n = summary[
        (summary["model"] == prior)
        & (summary["metric"] == "abs_rel")
        & (summary["alignment"] == method)
    ]
    for r in n.itertuples():
        if r.dataset not in (ALL, DATASETS_MEAN):
            out[f"n_images_{r.dataset}"] = int(r.n_images)
    return {k: v for k, v in out.items() if np.isfinite(v)}


def _order(res, col: str, pooled: tuple[str, ...]) -> list[str]:
    """Datasets in the order evaluated, then the pooled rows."""
    first = [d for d in res.per_image["dataset"].unique()]
    have = set(res.summary["dataset"]) if col == "summary" else set(res.wins["dataset"])
    return [d for d in first if d in have] + [d for d in pooled if d in have]


def metric_table(res, alignment: str, metric: str = "abs_rel"):
    """``metric`` per dataset (rows, pooled rows last) and model / prior (columns) for one
    alignment: a pivot of ``res.summary``."""
    s = res.summary[(res.summary["alignment"] == alignment) & (res.summary["metric"] == metric)]
    t = s.pivot_table(index="dataset", columns="model", values="value", aggfunc="first")
    models = [m for m in res.per_image["model"].unique() if m in t.columns]
    rows = _order(res, "summary", (ALL, SENSOR, DATASETS_MEAN))
    return t.reindex(index=rows, columns=models)


def win_pivot(res, prior: str = "ramp", metric: str = "win_fraction_abs_rel"):
    """Paired win fraction of every model over ``prior`` per dataset (rows) and alignment
    (columns), with the image count: a pivot of ``res.wins``."""
    w = res.wins[(res.wins["prior"] == prior) & (res.wins["metric"] == metric)]
    t = w.pivot_table(
        index=["dataset", "model"], columns="alignment", values="value", aggfunc="first"
    )
    order = {d: i for i, d in enumerate(_order(res, "wins", (ALL, SENSOR)))}
    t = t.reset_index()
    t["_o"] = t["dataset"].map(order)
    return t.sort_values(["_o", "model"]).drop(columns="_o").set_index(["dataset", "model"])


def findings(res) -> str:
    """The run's headline in words (Markdown), every number read from its tables."""
    model, prior, method = res.metrics["headline"].split(":")
    m = res.metrics
    a, b = m.get(f"abs_rel_{model}_{method}"), m.get(f"abs_rel_{prior}_{method}")
    c = m.get(f"abs_rel_constant_{method}")
    w = res.wins[
        (res.wins["model"] == model)
        & (res.wins["prior"] == prior)
        & (res.wins["alignment"] == method)
    ].set_index("dataset")
    if a is None or b is None or ALL not in w.index:
        return f"No {model} / {prior} pair was measured in {method}."
    tot = w.loc[ALL]
    verdict = "below" if a < b else "not below"
    lines = [
        f"Over {int(tot['n_images'])} images from {m['n_sources']} sources ({m['sources']}), "
        f"aligned by `{method}`, the {model}'s mean abs_rel is {a:.3f}, {verdict} the "
        f"{prior} prior's {b:.3f} (constant prior: {c:.3f}); the {model} beats the {prior} on "
        f"{tot['value']:.0%} of the images ({int(tot['wins'])} of {int(tot['n_images'])}).",
        "",
        "Per dataset (share of images where the model beats the prior):",
        "",
    ]
    for d, r in w.drop(index=[i for i in (ALL,) if i in w.index]).iterrows():
        lines.append(f"- {d}: {r['value']:.0%} ({int(r['wins'])} of {int(r['n_images'])})")
    return "\n".join(lines)
