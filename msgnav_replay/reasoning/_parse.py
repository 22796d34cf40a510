"""Tolerant parsers for the answer formats of MSGNav's four prompts (supplementary, prompts 1-4).

Every parser has the signature ``parser(text, context) -> ParseResult``, where ``context`` is the
prompt's variables (``RenderedPrompt.context``), used to check that answers name what was shown.
They accept case changes, markdown, code fences, prose around the answer and ``Object #5``-style ids.
An invalid answer still carries a decision: the parser's documented fallback, with ``problem`` saying
what was wrong in words the model can act on (the client sends it back in a repair request).

How a template's answers are read is its output declaration (:mod:`msgnav_replay.templates`):
:func:`declared_parser` reads them in the bundled format of this module, as JSON or a regular expression's
fields, or from the final line of a chain of thought.

Fallbacks:
- parse_object_ids (KSS): the first ``top_k`` objects in the order the prompt listed them (graph order).
- parse_find_target: Continue Exploration (keep exploring rather than commit to a wrong target).
- parse_frontier: the first listed frontier (the caller lists frontiers in its preferred order,
  e.g. nearest first, so the fallback is the caller's own heuristic).
- parse_yes_no (verify): No (an unverified target is not accepted).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from ..templates import OutputDeclaration, describe_format, final_line, json_answer, regex_answer
from ..vlm import Parser, ParseResult

KSS_FORMAT = "one object id per line, e.g.\n5\n12"
FIND_TARGET_FORMAT = "'Object <id>', 'Image <i>, <category>' or 'Continue Exploration' on the first line"
FIND_TARGET_FORMAT_NO_AVU = "'Object <id>' or 'Continue Exploration' on the first line"
FRONTIER_FORMAT = "'Frontier <i>' on the first line"
YES_NO_FORMAT = "'Yes' or 'No' on the first line"
MAX_CATEGORY_WORDS = 6

_FENCE = re.compile(r"^\s*```[\w-]*\s*$")
_MARKUP = re.compile(r"[*`~]|(?<!\w)_+|_+(?!\w)")
_LEADING = re.compile(r"^\s*(?:#{1,6}\s+|>\s*|[-+•·]\s+)*")
_OBJECT = re.compile(r"\bobject\s*(?:id\s*)?(?:no\.\s*|number\s*)?[:#]?\s*(\d+)\b", re.IGNORECASE)
_HASH_ID = re.compile(r"(?<![\w#])#\s*(\d+)\b")
_IMAGE_CATEGORY = re.compile(r"\bimage\s*#?\s*(\d+)\s*[,:;\-–]\s*(.+)", re.IGNORECASE)
_CONTINUE = re.compile(r"\bcontinue\s+(?:the\s+)?explor\w*", re.IGNORECASE)
_FRONTIER = re.compile(r"\b(?:frontier|image)\s*#?\s*(\d+)\b", re.IGNORECASE)
_BARE_NUMBER = re.compile(r"^\s*(\d+)\s*[.):]?\s*$")
_LIST_NUMBER = re.compile(r"^\s*\d+\s*[.)]\s+")
_LEADING_ID = re.compile(r"^\s*(?:id\s*)?[:#]?\s*(\d+)\b", re.IGNORECASE)
_YES_NO_START = re.compile(r"^\s*(?:answer\s*:\s*)?(yes|no)\b", re.IGNORECASE)
_YES_NO_ANY = re.compile(r"\b(yes|no)\b", re.IGNORECASE)
_CATEGORY_END = re.compile(r"[.;:!?()\[\]\n]")
_ARTICLE = re.compile(r"^(?:a|an|the|some)\s+", re.IGNORECASE)


@dataclass(frozen=True)
class TargetDecision:
    """The find-target answer: an object, an image showing an unlisted target (AVU), or keep exploring."""

    kind: Literal["object", "image", "continue"]
    object_id: int | None = None
    image_index: int | None = None
    category: str | None = None


CONTINUE_EXPLORATION = TargetDecision("continue")


def clean_lines(text: str) -> list[str]:
    """Non-empty lines of ``text`` without code fences, markdown emphasis, headers, quotes and bullets."""
    lines = []
    for raw in (text or "").splitlines():
        if _FENCE.match(raw):
            continue
        line = _LEADING.sub("", _MARKUP.sub("", raw)).strip()
        if line:
            lines.append(line)
    return lines


def _shown_object_ids(context: dict[str, Any]) -> list[int]:
    """Object ids in the order the prompt listed them: ``objects``, then those only in images/views."""
    ids: list[int] = [int(o["id"]) for o in context.get("objects", [])]
    for key in ("images", "views"):
        for entry in context.get(key, []):
            ids.extend(int(o["id"]) for o in entry.get("objects", []))
    return list(dict.fromkeys(ids))


def _ids_in_line(line: str) -> list[int]:
    """Ids a KSS answer line names: ``Object 5``/``#5`` anywhere, else a leading number per comma piece."""
    strong = [int(m.group(1)) for m in _OBJECT.finditer(line)] + [
        int(m.group(1)) for m in _HASH_ID.finditer(line)
    ]
    if strong:
        return strong
    ids = []
    for piece in re.split(r"[,;]", line):
        numbered = _LIST_NUMBER.match(piece)
        rest = piece[numbered.end() :] if numbered else piece
        match = _LEADING_ID.match(rest)
        if match:
            ids.append(int(match.group(1)))
        elif numbered:
            ids.append(int(re.match(r"\s*(\d+)", piece).group(1)))
    return ids


def _read_object_ids(text: str, context: dict[str, Any]) -> ParseResult:
    """KSS answer: object ids, one per line (``5``, ``Object 5``, ``#5``, ``5.``, bullets, ``5, 7, 9``).

    Ids not shown are dropped and reported in ``dropped_ids``; repeats keep their first place; at most
    ``top_k`` ids are kept. Invalid when no shown id remains; fallback: the first ``top_k`` listed objects.
    """
    shown = [int(o["id"]) for o in context.get("objects", [])]
    top_k = int(context.get("top_k", len(shown)))
    shown_set = set(shown)
    named = list(dict.fromkeys(i for line in clean_lines(text) for i in _ids_in_line(line)))
    kept = [i for i in named if i in shown_set][:top_k]
    dropped = tuple(i for i in named if i not in shown_set)
    if kept:
        return ParseResult(True, kept, None, dropped)
    listed = ", ".join(str(i) for i in shown[:30]) + (", ..." if len(shown) > 30 else "")
    problem = (
        f"the answer named no object id from the list (ids named: {list(dropped) or 'none'}; "
        f"listed ids: {listed})"
    )
    return ParseResult(False, shown[:top_k], problem, dropped)


def _category(raw: str) -> str:
    """``' a Potted plant. It is...'`` -> ``'potted plant'``: up to the first sentence mark, no article."""
    phrase = _CATEGORY_END.split(raw, maxsplit=1)[0]
    phrase = _ARTICLE.sub("", phrase.strip().strip("\"'“”‘’").strip())
    return " ".join(phrase.lower().split()).strip("\"'“”‘’ ,")


def _read_find_target(text: str, context: dict[str, Any]) -> ParseResult:
    """Find-target answer: the first line that holds ``Object <id>``, ``Image <i>, <category>`` or
    ``Continue Exploration`` decides (the earliest of them in that line); a bare number is an object id.

    Invalid: nothing recognisable, an object id that was not shown, an image number that is not a shown
    scene-graph image or view, an image answer when ``allow_new_category`` is off, an empty or overlong
    category. Fallback: Continue Exploration.
    """
    allow_new = bool(context.get("allow_new_category", False))
    shown_ids = _shown_object_ids(context)
    image_indices = sorted(int(e["index"]) for key in ("images", "views") for e in context.get(key, []))
    for line in clean_lines(text):
        candidates = []
        for pattern, kind in ((_OBJECT, "object"), (_IMAGE_CATEGORY, "image"), (_CONTINUE, "continue")):
            match = pattern.search(line)
            if match:
                candidates.append((match.start(), kind, match))
        bare = _BARE_NUMBER.match(line)
        if bare and not candidates:
            candidates.append((0, "object", bare))
        if not candidates:
            continue
        _, kind, match = min(candidates, key=lambda c: c[0])
        if kind == "continue":
            return ParseResult(True, CONTINUE_EXPLORATION)
        if kind == "image":
            inner_object = _OBJECT.search(match.group(2))
            if inner_object:
                kind, match = "object", inner_object
        if kind == "object":
            object_id = int(match.group(1))
            if object_id in shown_ids:
                return ParseResult(True, TargetDecision("object", object_id=object_id))
            problem = (
                f"Object {object_id} is not one of the objects shown "
                f"(ids: {', '.join(map(str, shown_ids)) or 'none'})"
            )
            return ParseResult(False, CONTINUE_EXPLORATION, problem, (object_id,))
        image_index = int(match.group(1))
        category = _category(match.group(2))
        if not allow_new:
            problem = "new categories are not offered here"
        elif image_index not in image_indices:
            problem = (
                f"Image {image_index} is not one of the scene images or views "
                f"(images: {', '.join(map(str, image_indices)) or 'none'})"
            )
        elif not category or len(category.split()) > MAX_CATEGORY_WORDS:
            problem = f"give a short category name after 'Image {image_index},'"
        else:
            return ParseResult(True, TargetDecision("image", image_index=image_index, category=category))
        return ParseResult(False, CONTINUE_EXPLORATION, problem)
    return ParseResult(False, CONTINUE_EXPLORATION, "no answer in the required form")


def _read_frontier(text: str, context: dict[str, Any]) -> ParseResult:
    """Explore-frontier answer: ``Frontier <i>`` (``Image <i>`` and a bare number also name frontier i).

    Invalid: nothing recognisable, or a number that is not a listed frontier. Fallback: the first frontier.
    """
    indices = [int(f["index"]) for f in context.get("frontiers", [])]
    fallback = indices[0] if indices else None
    for line in clean_lines(text):
        match = _FRONTIER.search(line) or _BARE_NUMBER.match(line)
        if not match:
            continue
        index = int(match.group(1))
        if index in indices:
            return ParseResult(True, index)
        problem = (
            f"Frontier {index} is not one of the frontiers shown ({', '.join(map(str, indices)) or 'none'})"
        )
        return ParseResult(False, fallback, problem)
    return ParseResult(False, fallback, "no frontier named")


def _read_yes_no(text: str, context: dict[str, Any]) -> ParseResult:
    """Verify answer: a line starting with Yes/No wins, else the first ``yes``/``no`` word. Fallback: No."""
    lines = clean_lines(text)
    for line in lines:
        match = _YES_NO_START.match(line)
        if match:
            return ParseResult(True, match.group(1).lower() == "yes")
    for line in lines:
        match = _YES_NO_ANY.search(line)
        if match:
            return ParseResult(True, match.group(1).lower() == "yes")
    return ParseResult(False, False, "neither Yes nor No in the answer")


Reader = Callable[[str, dict[str, Any]], ParseResult]
"""A bundled format's reader: a parser whose ``problem`` says what is wrong, not yet how to answer."""


def _kss_how(context: dict[str, Any]) -> str:
    return f"with {KSS_FORMAT}"


def _find_target_how(context: dict[str, Any]) -> str:
    return FIND_TARGET_FORMAT if context.get("allow_new_category") else FIND_TARGET_FORMAT_NO_AVU


@dataclass(frozen=True)
class BundledFormat:
    """One question's bundled answer format: its reader, how to answer it (for repair requests), and the
    decision fields a json or regex declaration fills for it (``fields_text``: those fields written in
    the bundled form, which the reader then checks against what was shown)."""

    read: Reader
    how: Callable[[dict[str, Any]], str]
    required_fields: tuple[str, ...]
    fields_text: Callable[[dict[str, Any]], str]

    def parse(self, text: str, context: dict[str, Any]) -> ParseResult:
        return _instructed(self.read(text, context), f"answer {self.how(context)}")


def _instructed(result: ParseResult, instruction: str) -> ParseResult:
    """``result`` with ``"; " + instruction`` after its problem (a valid result is unchanged)."""
    if result.valid or result.problem is None:
        return result
    return dataclasses.replace(result, problem=f"{result.problem}; {instruction}")


class FieldError(ValueError):
    """A decision field of a json or regex answer that has the wrong type (the message names it)."""


def _whole_number(fields: dict[str, Any], name: str) -> int | None:
    value = fields.get(name)
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise FieldError(f"'{name}' must be a whole number, got {value!r}")
    try:
        return int(value)
    except ValueError:
        raise FieldError(f"'{name}' must be a whole number, got {value!r}") from None


def _ids_text(fields: dict[str, Any]) -> str:
    """``ids``: a list of whole numbers, or text holding them."""
    ids = fields.get("ids")
    if isinstance(ids, str):
        return "\n".join(re.findall(r"\d+", ids))
    if not isinstance(ids, list):
        raise FieldError(f"'ids' must be a list of object ids, got {ids!r}")
    return "\n".join(str(_whole_number({"id": i}, "id")) for i in ids)


def _target_text(fields: dict[str, Any]) -> str:
    """``object_id`` names an object; else ``image`` (and ``category``) an unlisted target; neither:
    Continue Exploration."""
    object_id, image = _whole_number(fields, "object_id"), _whole_number(fields, "image")
    if object_id is not None:
        return f"Object {object_id}"
    if image is not None:
        return f"Image {image}, {fields.get('category') or ''}"
    return "Continue Exploration"


def _frontier_text(fields: dict[str, Any]) -> str:
    frontier = _whole_number(fields, "frontier")
    return "" if frontier is None else f"Frontier {frontier}"


def _yes_no_text(fields: dict[str, Any]) -> str:
    answer = fields.get("answer")
    if isinstance(answer, bool):
        return "Yes" if answer else "No"
    if not isinstance(answer, str):
        raise FieldError(f"'answer' must be true/false or yes/no, got {answer!r}")
    return answer


BUNDLED_FORMATS: dict[str, BundledFormat] = {
    "kss_select": BundledFormat(_read_object_ids, _kss_how, ("ids",), _ids_text),
    "find_target": BundledFormat(_read_find_target, _find_target_how, ("object_id",), _target_text),
    "explore_frontier": BundledFormat(
        _read_frontier, lambda context: FRONTIER_FORMAT, ("frontier",), _frontier_text
    ),
    "verify": BundledFormat(_read_yes_no, lambda context: YES_NO_FORMAT, ("answer",), _yes_no_text),
}
"""Each question's bundled format (keys: ``config.QUESTION_TEMPLATES``)."""


def parse_object_ids(text: str, context: dict[str, Any]) -> ParseResult:
    """KSS answer in the bundled format (:func:`_read_object_ids`)."""
    return BUNDLED_FORMATS["kss_select"].parse(text, context)


def parse_find_target(text: str, context: dict[str, Any]) -> ParseResult:
    """Find-target answer in the bundled format (:func:`_read_find_target`)."""
    return BUNDLED_FORMATS["find_target"].parse(text, context)


def parse_frontier(text: str, context: dict[str, Any]) -> ParseResult:
    """Explore-frontier answer in the bundled format (:func:`_read_frontier`)."""
    return BUNDLED_FORMATS["explore_frontier"].parse(text, context)


def parse_yes_no(text: str, context: dict[str, Any]) -> ParseResult:
    """Verify answer in the bundled format (:func:`_read_yes_no`)."""
    return BUNDLED_FORMATS["verify"].parse(text, context)


PARSERS = {name: bundled.parse for name, bundled in BUNDLED_FORMATS.items()}
"""The parser of each question's bundled answer format (keys: ``config.QUESTION_TEMPLATES``)."""


def declared_parser(template: str, declaration: OutputDeclaration | None) -> Parser:
    """The parser of ``template``'s answers as its output declaration says (none: the bundled format).

    A json or regex answer's fields are written in the bundled form and checked by the bundled reader
    (an id that was not shown is invalid whatever the format); every problem ends with how to answer,
    in the declared format's words, which the client's repair request passes on. Fallbacks are the
    bundled ones."""
    if declaration is None or declaration.format == "bundled":
        return BUNDLED_FORMATS[(declaration and declaration.parser) or template].parse
    if declaration.format == "final-line":
        bundled = BUNDLED_FORMATS[declaration.parser or template]
        lead = f"'{declaration.prefix}' followed by " if declaration.prefix else ""

        def parse_final_line(text: str, context: dict[str, Any]) -> ParseResult:
            how = declaration.instruction or (
                f"with your reasoning first, then a final line: {lead}{bundled.how(context)}"
            )
            return _instructed(bundled.read(final_line(text, declaration), context), f"answer {how}")

        return parse_final_line
    bundled = BUNDLED_FORMATS[template]
    extract = json_answer if declaration.format == "json" else regex_answer
    how = f"answer {describe_format(declaration)}"

    def parse_fields(text: str, context: dict[str, Any]) -> ParseResult:
        answer = extract(text, declaration)
        problem = answer.problem
        if problem is None:
            try:
                return _instructed(bundled.read(bundled.fields_text(answer.fields), context), how)
            except FieldError as error:
                problem = str(error)
        fallback = bundled.read("", context).decision
        return ParseResult(False, fallback, f"{problem}; {how}")

    return parse_fields
