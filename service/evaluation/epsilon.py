"""Choose the ranking weight ε from the sweep on "similar" objects and write it to a manifest.

ffhflow-method.md §8 and §14 #1: ε is not published; we grid-search it in simulation. Only
trials whose object belongs to the ``similar`` split count (never ``novel``: that is the test
of generalisation). The ε with the highest success rate wins; ties go to the ε closest to the
manifest's current value, then to the smaller ε.

The manifest's ``ranking`` block gets ``epsilon``, ``placeholder: false`` and a ``tuned``
record (trials, success per ε, source files). ``manifest.json`` is not in its own checksum
list (``files`` covers the graphs and the basis), so the checksums stay valid; the new file
is validated with :func:`~service.runtime.manifest.parse_manifest` and every listed file is
re-verified before it replaces the old one (atomically).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from service.errors import InvalidInput
from service.evaluation.manifest_edit import model_version_dir, rewrite_manifest
from service.evaluation.report import SIMILAR, Rate, merge, success_rate


@dataclass(frozen=True)
class EpsilonChoice:
    """The chosen ε and the sweep it came from.

    Attributes:
        epsilon: The winner.
        rates: ε -> success on the similar trials.
        trials: Similar trials used.
    """

    epsilon: float
    rates: Mapping[float, Rate]
    trials: int


def choose_epsilon(
    results: Sequence[Mapping[str, Any]], model: str, *, current: float = 0.5
) -> EpsilonChoice:
    """The best ε of ``model`` on the similar trials of ``results``.

    Raises:
        InvalidInput: No similar trial of ``model`` with an ε sweep.
    """
    data = merge(results)
    records = [r for r in data["records"] if r["split"] == SIMILAR]
    names: list[str] = []
    for record in records:
        for name in record.get("methods", {}).get(model, {}).get("variants", {}):
            if name.startswith("eps=") and name not in names:
                names.append(name)
    if not names:
        raise InvalidInput(
            f"results: no 'similar' trial of {model!r} with an ε sweep (run eval-sim with "
            "--objects similar and this model)",
            field="results",
        )
    rates = {float(name[4:]): success_rate(records, model, name) for name in names}
    best = max(
        rates,
        key=lambda eps: (rates[eps].rate, -abs(eps - current), -eps),
    )
    trials = next(iter(rates.values())).trials
    return EpsilonChoice(epsilon=best, rates=rates, trials=trials)


def write_epsilon(
    model_store: str | Path,
    model: str,
    choice: EpsilonChoice,
    *,
    version: str | None = None,
    sources: Sequence[str] = (),
) -> Path:
    """Write ``choice`` into the manifest of ``model`` (latest version unless ``version``).

    Returns:
        The manifest's path.

    Raises:
        InvalidInput: No such model or version, or the edited manifest does not validate.
        ModelLoadError: A file listed in the manifest fails its checksum.
    """
    directory = model_version_dir(model_store, model, version)

    def edit(data: dict[str, Any]) -> None:
        ranking = dict(data.get("ranking") or {})
        ranking["epsilon"] = float(choice.epsilon)
        ranking["placeholder"] = False
        ranking["tuned"] = {
            "by": "ffhflow eval-sim choose-epsilon",
            "utc": datetime.now(UTC).replace(microsecond=0).isoformat(),
            "split": SIMILAR,
            "trials": choice.trials,
            "success_rate": {
                f"{eps:.1f}": round(rate.rate, 4) for eps, rate in choice.rates.items()
            },
            "results": list(sources),
        }
        data["ranking"] = ranking

    return rewrite_manifest(directory, edit)
