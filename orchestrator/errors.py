"""Errors shared by the CLI commands."""

from __future__ import annotations

from os import PathLike


class UserError(Exception):
    """An error caused by the user's input; printed as one line, exit code 2."""


def check_output_path(path: str | PathLike[str], what: str, folder: bool = False,
                      figure: bool = False) -> None:
    """Raise UserError (naming ``what``, e.g. ``--out``) when ``path`` cannot be written: a
    component of it is a regular file (``folder``: or the path itself is one; else: the path is
    a folder), or (``figure``) matplotlib cannot write its file type."""
    from pathlib import Path

    path = Path(path)
    if figure and path.suffix:
        from matplotlib.backend_bases import FigureCanvasBase

        kinds = FigureCanvasBase.get_supported_filetypes()
        if path.suffix[1:].lower() not in kinds:
            raise UserError(f"{what} = {path}: matplotlib cannot write {path.suffix} files; use "
                            f".png (the default), .svg or .pdf ({', '.join(sorted(kinds))})")
    if not folder and path.is_dir():
        raise UserError(f"{what} = {path}: that is a folder; give a file name, e.g. "
                        f"{path / 'NAME'}")
    for parent in ([path] if folder else []) + list(path.parents):
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"{what} = {path}: {parent} is a file, not a folder; choose a "
                                f"{'folder' if folder else 'file'} outside it")
            return
