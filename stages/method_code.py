"""``korol-stage method-code``: what a variant's results depend on, as a JSON file for DVC."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import MethodOpt, ParamsOpt, SetOpt, handle_errors, read_params


@handle_errors
def method_code(
    method: MethodOpt,
    out: Annotated[Path | None, typer.Option(help="JSON file (default: build/methods/<method>.json).")] = None,
    evaluate_out: Annotated[Path | None, typer.Option(
        help="JSON file of the evaluate-time settings (default: <out> with .evaluate.json).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
) -> None:
    """Write the variant's method, settings and the hashes of the modules its method imports;
    its evaluate-time settings to a second file."""
    import json

    from korol.atomic import check_writable, write_text
    from korol.methods._code import evaluate_settings, variant_code

    p = read_params(params, set_)
    out = out or Path("build/methods") / f"{method}.json"
    evaluate_out = evaluate_out or out.with_name(f"{out.stem}.evaluate.json")
    check_writable(json_files=(out, evaluate_out))
    code = variant_code(p, method)
    for path, content in ((out, code), (evaluate_out, evaluate_settings(p, method))):
        text = json.dumps(content, indent=1, sort_keys=True) + "\n"
        if not path.is_file() or path.read_text() != text:  # unchanged: left alone, mtime and all
            write_text(path, text)
    typer.echo(f"{method}: {code['method']} method, {len(code['code'])} modules -> {out}; "
               f"evaluate-time settings -> {evaluate_out}")
