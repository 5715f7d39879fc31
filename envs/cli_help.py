"""``--help`` text for tyro CLIs built on frozen config dataclasses (envs' and gcgjax's).

tyro reads attribute docstrings itself, but keeps a line break before every source line that does
not start with a letter: a multi-line docstring whose continuation line begins with "(" or "``"
shows ragged in ``--help``. ``with_field_help`` gives each field its docstring once, paragraphs
joined into single lines, as its help text. It lives here, not in gcgjax, because ``envs`` does
not import ``gcgjax`` (``python -m envs.render`` uses it too).
"""
from __future__ import annotations

import dataclasses
import functools
import re
import types
import typing


def _paragraphs(doc: str) -> str:
    """``doc`` with each paragraph's lines joined by single spaces; paragraphs kept apart."""
    return "\n\n".join(" ".join(p.split()) for p in re.split(r"\n\s*\n", doc)).strip()


@functools.cache
def with_field_help(cls: type) -> type:
    """``cls`` (for ``tyro.cli``) with each field's docstring, in it and its nested dataclasses,
    set once as that field's help text (``metadata["help"]``), each paragraph joined into one
    line. A nested dataclass field without a docstring gets its class docstring, which tyro
    shows as the group's description. A field that already has a help text keeps it."""
    import docstring_parser  # tyro's own parser of attribute docstrings

    docs = {p.arg_name: p.description for p in docstring_parser.parse_from_object(cls).params}
    hints = typing.get_type_hints(cls)  # Annotated[...] unwrapped
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        doc = docs.get(f.name)
        if dataclasses.is_dataclass(hint):
            with_field_help(hint)
            doc = doc or hint.__doc__
        if doc and "help" not in f.metadata:
            f.metadata = types.MappingProxyType({**f.metadata, "help": _paragraphs(doc)})
    return cls
