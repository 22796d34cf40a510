"""Prompt templates: strict Jinja rendering of a question to a VLM, with its images.

Where templates are found and how a template declares its answer format is
:mod:`msgnav_replay.templates` (which imports no litellm, for the check before a run). Rendering is
strict (a missing variable is an error that names it), every template used is hashed (sha256 of its
source) for the run manifest, and the variables are kept as a JSON copy (``context``)
that embedded local providers read. The rendered text is tidied (trailing spaces, repeated blank lines),
so templates need no whitespace-control gymnastics.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jinja2
import numpy as np

from ..config import PromptConfig
from ..templates import (
    BUNDLED_TEMPLATES_DIR,
    OutputDeclaration,
    PromptError,
    TemplateSource,
    available_templates,
    jinja_environment,
    load_template_source,
)
from ._images import PromptImage, PromptImageInput, encode_prompt_image

__all__ = [
    "BUNDLED_TEMPLATES_DIR",
    "PromptError",
    "RenderedPrompt",
    "available_templates",
    "load_template_source",
    "render_prompt",
    "render_recorded_prompt",
]


@dataclass
class RenderedPrompt:
    """What one VLM question sends: text, images in order ("Image 1" is ``images[0]``), and provenance."""

    template: str
    template_sha256: str
    text: str
    images: list[PromptImage]
    context: dict[str, Any]
    """JSON copy of the template variables; read by embedded local providers, never sent to remote models."""
    output: OutputDeclaration | None = None
    """How the template says its answer is read (``templates.OutputDeclaration``); None: not declared."""
    shown_variables: frozenset[str] | None = None
    """The variables the template reads: all that an embedded local provider is given (None: all)."""

    def provider_variables(self) -> dict[str, Any]:
        """``context`` without the variables the template does not show."""
        if self.shown_variables is None:
            return self.context
        return {name: value for name, value in self.context.items() if name in self.shown_variables}


_used_templates: dict[str, str] = {}
_used_lock = threading.Lock()

_compiled: dict[tuple[str, str], jinja2.Template] = {}
_compiled_lock = threading.Lock()


def _compile(source: TemplateSource, config: PromptConfig) -> jinja2.Template:
    key = (str(source.path), source.sha256)
    with _compiled_lock:
        if key not in _compiled:
            try:
                _compiled[key] = jinja_environment(config).from_string(source.source)
            except jinja2.TemplateSyntaxError as error:
                raise PromptError(
                    f"template '{source.name}' ({source.path}:{error.lineno}): {error.message}"
                ) from None
        return _compiled[key]


def _json_default(value: Any) -> Any:
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, frozenset, tuple)):
        return sorted(value) if isinstance(value, (set, frozenset)) else list(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def to_json_context(variables: dict[str, Any], *, template: str) -> dict[str, Any]:
    """A JSON round-trip copy of ``variables`` (numpy scalars become Python numbers, tuples lists)."""
    try:
        return json.loads(json.dumps(variables, default=_json_default, sort_keys=True))
    except (TypeError, ValueError) as error:
        raise PromptError(f"template '{template}': variables are not JSON-serialisable ({error})") from None


def check_image_indices(name: str, context: dict[str, Any], num_images: int, leading_images: int = 0) -> None:
    """Every entry of a list variable that carries an ``index`` names a distinct image position in
    ``leading_images + 1 .. num_images`` (the first ``leading_images`` images are shown without an entry,
    e.g. a goal image)."""
    if num_images < leading_images:
        raise PromptError(
            f"template '{name}': {leading_images} leading image(s) expected, {num_images} given"
        )
    seen: dict[int, str] = {}
    for key, entries in sorted(context.items()):
        if not isinstance(entries, list):
            continue
        for position, entry in enumerate(entries):
            if not isinstance(entry, dict) or "index" not in entry:
                continue
            index = entry["index"]
            where = f"template '{name}': {key}[{position}].index"
            if not isinstance(index, int) or isinstance(index, bool):
                raise PromptError(f"{where} must be an int, got {index!r}")
            if not leading_images < index <= num_images:
                raise PromptError(
                    f"{where} = {index} is not an image position in {leading_images + 1}..{num_images}"
                )
            if index in seen:
                raise PromptError(f"{where} = {index} is already used by {seen[index]}")
            seen[index] = f"{key}[{position}]"


def tidy_text(text: str) -> str:
    """Trailing spaces removed, runs of blank lines collapsed to one, one final newline."""
    lines = [line.rstrip() for line in text.strip().splitlines()]
    kept = [line for i, line in enumerate(lines) if line or (i > 0 and lines[i - 1])]
    return "\n".join(kept) + "\n"


def render_prompt(
    name: str,
    variables: dict[str, Any],
    images: Sequence[PromptImageInput],
    config: PromptConfig,
    *,
    leading_images: int = 0,
) -> RenderedPrompt:
    """Render template ``name`` with ``variables``; encode ``images`` (Image 1 = ``images[0]``) as JPEG.

    Entries of list variables that carry an ``index`` name their image's 1-based position; the first
    ``leading_images`` images have no entry (:func:`check_image_indices`).

    Raises:
        PromptError: unknown template, a variable the template needs is missing (named), variables that are
            not JSON-serialisable, or image indices that do not match the images passed.
    """
    context = to_json_context(variables, template=name)
    for position, image in enumerate(images, start=1):
        if not isinstance(image, PromptImageInput):
            kind = type(image).__name__
            raise PromptError(f"template '{name}': image {position} is {kind}, not PromptImageInput")
    check_image_indices(name, context, len(images), leading_images)
    source, text = _render_text(name, context, config)
    encoded = [encode_prompt_image(image, config) for image in images]
    return _rendered(source, text, encoded, context, config)


def render_recorded_prompt(
    name: str,
    context: dict[str, Any],
    images: Sequence[PromptImage],
    config: PromptConfig,
    *,
    leading_images: int = 0,
) -> RenderedPrompt:
    """Render template ``name`` again with a call's recorded variables (``RenderedPrompt.context``) and the
    images it sent, already encoded (a run folder's ``images/``): the prompt another template makes of
    the same call.

    Raises:
        PromptError: as :func:`render_prompt`.
    """
    check_image_indices(name, context, len(images), leading_images)
    source, text = _render_text(name, context, config)
    return _rendered(source, text, list(images), context, config)


def _render_text(name: str, context: dict[str, Any], config: PromptConfig) -> tuple[TemplateSource, str]:
    source = load_template_source(name, config)
    template = _compile(source, config)
    try:
        text = template.render(**context)
    except jinja2.UndefinedError as error:
        raise PromptError(f"template '{name}' ({source.path}): missing variable: {error.message}") from None
    except jinja2.TemplateError as error:
        raise PromptError(f"template '{name}' ({source.path}): {error}") from None
    with _used_lock:
        _used_templates[name] = source.sha256
    return source, tidy_text(text)


def _rendered(
    source: TemplateSource,
    text: str,
    images: list[PromptImage],
    context: dict[str, Any],
    config: PromptConfig,
) -> RenderedPrompt:
    return RenderedPrompt(
        source.name,
        source.sha256,
        text,
        images,
        context,
        output=source.output,
        shown_variables=source.variable_names(config),
    )


def template_hashes() -> dict[str, str]:
    """{template name: sha256 of its source} for every template rendered in this process (run manifest)."""
    with _used_lock:
        return dict(sorted(_used_templates.items()))
