"""Commands on the instructions' language: `language check`, which task each wording lies nearest to, and
`language fit`, which refits the catalog adapter the default encoder reads through."""

from __future__ import annotations

import argparse
from pathlib import Path

from hulc2_app.cli.common import AddCommand


def _fit(args: argparse.Namespace) -> dict:
    from hulc2_app import language_adapter
    from hulc2_app.language import ADAPTED, SentenceEncoder
    from hulc2_app.tasks import catalog

    base = args.encoder.removesuffix(ADAPTED)
    wordings = {task.name: task.train for task in catalog.CATALOG}
    adapter = language_adapter.fit_wordings(wordings, base, SentenceEncoder(base).encode)
    out = args.out or language_adapter.ADAPTER_PATH
    language_adapter.save(out, adapter)
    return {"adapter": str(out), "base": base, "tasks": len(wordings),
            "wordings": sum(map(len, wordings.values())), "fingerprint": adapter.fingerprint}


def _language(args: argparse.Namespace) -> dict:
    if args.action == "fit":
        return _fit(args)
    from hulc2_app.evaluate.language_check import check_language, held_out_wordings
    from hulc2_app.evaluate.paraphrases import read_paraphrases
    from hulc2_app.language import shared_encoder

    if args.paraphrases:
        wordings, source = read_paraphrases(args.paraphrases), str(args.paraphrases)
    else:
        wordings, source = held_out_wordings(), "held-out"
    return check_language(wordings, shared_encoder(args.encoder), source).to_dict()


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    from hulc2_app.language import DEFAULT_MODEL

    p = add("language", "language check: for each wording the catalog task whose training wordings it lies nearest "
                        "to (sentence embeddings, as the models read it); per-task and overall accuracy, the "
                        "confusions. language fit: refit the catalog adapter (after the catalog's training "
                        "wordings change; models trained before read the old one)", _language)
    p.add_argument("action", choices=("check", "fit"))
    p.add_argument("--out", type=Path, metavar="FILE", help="fit: where to write the adapter (default: the one the "
                                                            "package ships, hulc2_app/language_adapter.npz)")
    p.add_argument("--paraphrases", metavar="FILE", help="JSON object: task name -> list of instructions (default: "
                                                         "each task's held-out wording)")
    p.add_argument("--encoder", default=DEFAULT_MODEL, help=f"sentence encoder (default: {DEFAULT_MODEL}, the one the "
                                                            "models are trained with; a local folder or another "
                                                            "installed model)")
