"""``korol-stage method-code``: what a variant's results depend on, as a JSON file for DVC."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages.common import fail, stage


@stage()
def method_code(
    method: Annotated[str | None, typer.Option(help="Variant of params.yaml methods, e.g. korol.")] = None,
    all_: Annotated[bool, typer.Option("--all", help="Every variant of params.yaml methods, into --out-dir (what dvc.yaml runs).")] = False,
    out: Annotated[Path | None, typer.Option(help="JSON file (default: <out-dir>/<method>.json).")] = None,
    evaluate_out: Annotated[Path | None, typer.Option(
        help="JSON file of the evaluate-time settings (default: <out> with .evaluate.json).")] = None,
    out_dir: Annotated[Path, typer.Option(help="Folder of the files (default: build/methods).")] = Path("build/methods"),
    p: Params | None = None,
) -> None:
    """Write the variant's method, settings and the hashes of the modules its method imports;
    its evaluate-time settings to a second file (``<variant>.json``, ``<variant>.evaluate.json``)."""
    import json

    from korol.atomic import check_writable, write_text
    from korol.methods._code import evaluate_settings, variant_code

    if all_ == (method is not None):
        fail("name one variant with --method, or pass --all")
    if all_ and (out or evaluate_out):
        fail("--out and --evaluate-out name one variant's files; with --all use --out-dir")
    for name in (list(p.methods) if all_ else [method]):
        path = out or out_dir / f"{name}.json"
        evaluate_path = evaluate_out or path.with_name(f"{path.stem}.evaluate.json")
        check_writable(json_files={path: "method-code", evaluate_path: "method-code"})
        code = variant_code(p, name)
        for target, content in ((path, code), (evaluate_path, evaluate_settings(p, name))):
            text = json.dumps(content, indent=1, sort_keys=True) + "\n"
            if not target.is_file() or target.read_text() != text:  # unchanged: left alone, mtime and all
                write_text(target, text)
        typer.echo(f"{name}: {code['method']} method, {len(code['code'])} modules -> {path}; "
                   f"evaluate-time settings -> {evaluate_path}")
