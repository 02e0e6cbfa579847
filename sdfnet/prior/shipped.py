"""The priors that ship inside the package, so that ``sdfnet reconstruct INPUT`` runs right after
``pip install``, with no training.

Each lives in ``sdfnet/prior/weights/<name>/``: its checkpoint (``latest.pt``, the format
``sdfnet train`` writes: decoder, codes, encoder, heights and size priors), ``card.json`` (the
checkpoint's SHA-256 and size, its families, a one-line summary: what ``sdfnet models`` lists)
and ``MODEL_CARD.md`` (recipe, exact commands, data hash, training time and hardware, held-out and
real-object figures). A checkpoint is hashed against its card before it is loaded: a corrupt or
altered file is refused in one line and nothing runs. Nothing here touches the network.
"""

from __future__ import annotations

import json
from pathlib import Path

from sdfnet.errors import SdfnetError
from sdfnet.io import file_sha256

WEIGHTS = Path(__file__).parent / "weights"
"""Where the shipped priors lie: one folder each (every ``root`` argument below defaults to it)."""

DEFAULT_PRIOR = "standard"
"""The prior ``sdfnet reconstruct INPUT`` uses when no run is given."""

CARD_FORMAT = "sdfnet-model-card/1"


def read_card(name: str, root: Path | None = None) -> dict:
    """The card of the shipped prior ``name`` (``card.json``), with ``folder`` added; one-line
    errors for an unknown name or an unreadable card."""
    root = WEIGHTS if root is None else root
    folder = root / name
    names = available(root)
    if name not in names:
        raise SdfnetError(f"no shipped prior named {name!r} (shipped: {', '.join(names) or 'none'}; "
                          f"sdfnet models lists them)")
    path = folder / "card.json"
    try:
        card = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise SdfnetError(f"{path}: not a readable model card ({type(e).__name__})") from None
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT or not {"checkpoint", "sha256"} <= set(card):
        raise SdfnetError(f"{path}: not an sdfnet model card ({CARD_FORMAT} with checkpoint and sha256)")
    return {**card, "name": name, "folder": str(folder)}


def available(root: Path | None = None) -> list[str]:
    """The names of the shipped priors (folders holding a ``card.json``), sorted."""
    root = WEIGHTS if root is None else root
    return sorted(p.parent.name for p in root.glob("*/card.json")) if root.is_dir() else []


def verified_checkpoint(name: str = DEFAULT_PRIOR, root: Path | None = None) -> Path:
    """The checkpoint file of the shipped prior ``name``, once its SHA-256 matches its card's:
    a missing, corrupt or altered file is refused in one line (``SdfnetError``) before anything
    loads it."""
    return _verified(read_card(name, root))


def _verified(card: dict) -> Path:
    """``card``'s checkpoint path, its SHA-256 checked against the card (``verified_checkpoint``)."""
    name, path = card["name"], Path(card["folder"]) / card["checkpoint"]
    if not path.is_file():
        raise SdfnetError(f"{path}: the shipped prior {name!r} has no checkpoint (reinstall sdfnet)")
    digest = file_sha256(path)
    if digest != card["sha256"]:
        raise SdfnetError(f"{path}: SHA-256 {digest[:12]}... does not match its model card's {card['sha256'][:12]}...: "
                          f"the shipped prior {name!r} is corrupt or altered (reinstall sdfnet)")
    return path


def list_priors(root: Path | None = None, verify: bool = True) -> list[dict]:
    """Every shipped prior's card (what ``sdfnet models`` prints), each with ``verified``: whether
    its checkpoint's SHA-256 matches the card (hashing 5 MB takes milliseconds), and the
    ``error`` where it does not."""
    out = []
    for name in available(root):
        card = read_card(name, root)
        if verify:
            try:
                _verified(card)
                card["verified"] = True
            except SdfnetError as e:
                card.update(verified=False, error=str(e))
        out.append(card)
    return out


def resolve_prior(run: str | Path | None, name: str | None = None, root: Path | None = None) -> tuple[Path, dict]:
    """Which prior a reconstruction uses: the training run (or checkpoint file) ``run`` where one
    is given, else the shipped prior ``name`` (default ``DEFAULT_PRIOR``), its checkpoint verified
    against its card. Returns ``(path to load, report)``; the report (``"prior"`` in ``--json``)
    says which was used, and that a shipped prior named beside a run was not (the run wins)."""
    if run is not None:
        report = {"source": "run", "path": str(run)}
        if name is not None:
            report["ignored_shipped"] = name
        return Path(run), report
    card = read_card(name or DEFAULT_PRIOR, root)
    path = _verified(card)
    return path, {"source": "shipped", "name": card["name"], "version": card.get("version", ""), "sha256": card["sha256"],
                  "path": str(path)}
