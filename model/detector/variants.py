"""The decoder's priors and the paper's variants, with their names and labels: the one table the
command line, the decoder config, the shipped set, the report and the inspector loop over.

A variant is named by its priors, ``none`` or a comma list in this table's order
(``feat,loc,query``); checkpoints and run folders spell it with dashes (``feat-loc-query``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Prior:
    """One 2D prior: its ``--priors`` name, its :class:`PriorConfig` field and its label."""

    name: str
    field: str
    label: str


#: The priors, in the order a variant's name lists them.
PRIORS: tuple[Prior, ...] = (
    Prior("feat", "feature", "Feature-map priors"),
    Prior("loc", "location", "Location priors"),
    Prior("depth", "depth_location", "Depth-guided rays"),  # beyond the paper: loc along the depth prior
    Prior("query", "query", "Query priors"),
    Prior("lidar", "lidar", "Lidar reference points"),
)


@dataclass(frozen=True)
class Variant:
    """A decoder variant: ``name`` as ``--priors`` spells it, ``label`` as the paper's tables do,
    ``ablation`` for the lidar ablation beside the paper's Tables 1 and 2."""

    name: str
    label: str
    ablation: bool = False

    @property
    def slug(self) -> str:
        return slug(self.name)


VANILLA = "none"
ALL_PRIORS = "feat,loc,query"
ABLATION = "feat,lidar"
#: Every variant we train and ship: the paper's Tables 1 and 2 in order, then the ablation.
TABLE: tuple[Variant, ...] = (
    Variant(VANILLA, "vanilla"),
    Variant("feat", "+feat"),
    Variant("feat,loc", "+feat +loc"),
    Variant(ALL_PRIORS, "+feat +loc +query"),
    Variant(ABLATION, "+feat +lidar (ablation)", ablation=True),
)
PAPER_VARIANTS: tuple[str, ...] = tuple(v.name for v in TABLE if not v.ablation)
ALL_VARIANTS: tuple[str, ...] = tuple(v.name for v in TABLE)
#: Decoder variants past the paper, shipped and shown when their run is there: the depth-guided
#: location priors (the paper's future work), six points a ray, half the 5 m sampling's queries.
DEPTH_GUIDED = "feat,loc,depth,query"
EXTENSIONS: tuple[Variant, ...] = (Variant(DEPTH_GUIDED, "+feat +loc (depth-guided) +query"),)
#: Every variant of the decoder, as ``--priors`` spells it.
DECODER_VARIANTS: tuple[str, ...] = ALL_VARIANTS + tuple(v.name for v in EXTENSIONS)
#: Detectors beside the decoder: the paper's single-camera baseline (Table 3). Shown and shipped
#: when their checkpoint is there; they have no priors to toggle.
BASELINES: tuple[Variant, ...] = (Variant("single-camera", "single-camera baseline"),)
#: Everything a shipped folder may hold, in the order the inspector lists it.
SHOWN_VARIANTS: tuple[str, ...] = ALL_VARIANTS + tuple(v.name for v in (*EXTENSIONS, *BASELINES))
#: The overfitting runs of the paper's Sec. IV-D (Fig. 5): vanilla and all priors.
OVERFIT: tuple[str, ...] = (VANILLA, ALL_PRIORS)

_BY_NAME = {v.name: v for v in (*TABLE, *EXTENSIONS)}
_LABELS = {v.name: v.label for v in (*TABLE, *EXTENSIONS, *BASELINES)}


def slug(name: str) -> str:
    """The variant's name in file and folder names: ``feat,loc`` -> ``feat-loc``."""
    return name.replace(",", "-")


def label(name: str) -> str:
    """The label of a variant (``none`` is vanilla); a name outside the table is its own label."""
    return _LABELS.get(name, name)


def name_of(parts) -> str:
    """The variant named by a set of prior names, in the table's order (``none`` for none)."""
    order = [p.name for p in PRIORS if p.name in parts]
    return ",".join(order) or VANILLA


def check_combination(parts) -> None:
    """Raise ValueError (naming ``--priors``) unless the priors ``parts`` can be combined."""
    if "depth" in parts and "loc" not in parts:
        raise ValueError("--priors: depth places the location priors' points; it needs loc")
    if "query" in parts and "loc" not in parts:
        raise ValueError("--priors: query priors need loc (they initialise the ray queries)")
    if "loc" in parts and "lidar" in parts:
        raise ValueError("--priors: loc and lidar both place the reference points; pick one")


def prior_names(text: str) -> frozenset[str]:
    """The priors of a variant named ``none`` or by a comma list of prior names; ValueError
    (naming ``--priors``) for an unknown name or a combination that cannot be."""
    parts = [] if text in ("", VANILLA) else text.split(",")
    known = [p.name for p in PRIORS]
    if any(p not in known for p in parts):
        raise ValueError(f"--priors: expected {VANILLA} or a comma list of {', '.join(known)}; got {text!r}")
    check_combination(parts)
    return frozenset(parts)


def shown_priors(variant: str) -> frozenset[str]:
    """The priors the checkboxes show for ``variant``: its own, or none for a detector outside
    the table (a results file, a plugged-in detector)."""
    return prior_names(variant) if variant in _BY_NAME else frozenset()


def one_toggle_away(variant: str, available) -> list[str]:
    """The variants among ``available`` that one prior's checkbox reaches from ``variant`` (in
    the order of :data:`PRIORS`); a flip to a combination that cannot be is skipped. From a
    detector outside the table, the checkboxes reach the table's variants of one prior."""
    shown = shown_priors(variant)
    found = []
    for prior in PRIORS:
        parts = shown - {prior.name} if prior.name in shown else shown | {prior.name}
        try:
            name = name_of(prior_names(name_of(parts)))
        except ValueError:
            continue
        if name in available and name != variant and name not in found:
            found.append(name)
    return found
