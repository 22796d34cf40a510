"""Prompt templates as files: where a template is found, how its answer is read (the output declaration at
its top), and the check of a template before any request. Imports neither litellm nor the replay, so
``prompts check`` and the check ``eval`` runs first cost well under the replay's imports.

Templates live in the bundled package ``msgnav_replay.prompts`` (the repository's ``prompts/`` folder);
``PromptConfig.templates_dir`` names a folder whose files replace the bundled template of the same name.

**Output declaration.** A template says how its answer is read in a Jinja comment that opens the file, a
YAML mapping under ``output``::

    {#- output:
      format: json            # bundled | json | regex | final-line
      schema: {type: object, properties: {object_id: {type: [integer, "null"]}}}
    -#}

- ``bundled``: the bundled parser of ``parser`` (default: the template's own name);
- ``json``: the reply's JSON object (code fences and prose around it allowed), checked against ``schema``
  (a JSON schema whose ``properties`` name the fields the decision needs);
- ``regex``: the first match of ``pattern`` in the reply; its named groups are the decision's fields;
- ``final-line``: a chain of thought, then a final line read by the bundled parser: the last line, or the
  text after the last ``prefix`` (e.g. ``"Answer:"``).

``instruction`` (optional) replaces the words a repair request uses to say how to answer. A template
without a declaration is read in the bundled format of its name; ``prompts check`` says so.
"""

from __future__ import annotations

import hashlib
import json
import re
import threading
import traceback
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

import jinja2
import jinja2.meta
import jinja2.nodes
import yaml

from .config import PromptConfig

TEMPLATE_SUFFIX = ".j2"
BUNDLED_TEMPLATES_DIR = Path(str(files("msgnav_replay.prompts")))
OUTPUT_FORMATS = ("bundled", "json", "regex", "final-line")
OutputFormat = Literal["bundled", "json", "regex", "final-line"]
_DECLARATION = re.compile(r"\A\s*\{#-?\s*(output\s*:.*?)-?#\}", re.DOTALL)
_JINJA_NAMES = {"loop", "self", "caller", "varargs", "kwargs", "super"}
"""Names Jinja itself defines inside loops, macros and blocks."""
_JSON_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL | re.IGNORECASE)


class PromptError(ValueError):
    """A template that cannot be found or rendered, or variables that do not fit it; names the template."""


@dataclass(frozen=True)
class OutputDeclaration:
    """How a template's answer is read (the module docstring)."""

    format: OutputFormat
    parser: str | None = None
    """``bundled`` and ``final-line``: the bundled parser to use (a template name); None: the template's."""
    schema: dict[str, Any] | None = None
    """``json``: the JSON schema the answer object must satisfy."""
    pattern: str | None = None
    """``regex``: the regular expression, its named groups the decision's fields."""
    prefix: str | None = None
    """``final-line``: the answer is the text after the last occurrence of this (default: the last line)."""
    instruction: str | None = None
    """Replaces the generated description of the format in repair requests."""
    line: int = 1
    """Line of the template where the declaration starts."""

    @property
    def fields(self) -> tuple[str, ...]:
        """The decision fields the declaration can fill: the schema's properties or the named groups."""
        if self.format == "json":
            return tuple(sorted((self.schema or {}).get("properties", {})))
        if self.format == "regex" and self.pattern is not None:
            return tuple(sorted(re.compile(self.pattern).groupindex))
        return ()


@dataclass(frozen=True)
class TemplateSource:
    name: str
    path: Path
    source: str
    sha256: str
    overridden: bool
    """True when the file comes from ``PromptConfig.templates_dir`` instead of the bundled package."""

    @property
    def output(self) -> OutputDeclaration | None:
        """The template's output declaration; None when it has none. Raises DeclarationError."""
        return _declaration(self)

    def variable_names(self, config: PromptConfig) -> frozenset[str]:
        """The top-level variables the template reads (Jinja's static analysis, every branch included):
        what an embedded local provider is given of the variables (it reads what the prompt shows)."""
        key = (str(self.path), self.sha256)
        with _declarations_lock:
            names = _variable_names.get(key)
        if names is None:
            ast = jinja_environment(config).parse(self.source)
            names = frozenset(jinja2.meta.find_undeclared_variables(ast))
            with _declarations_lock:
                _variable_names[key] = names
        return names


class DeclarationError(PromptError):
    """An output declaration that cannot be read; names the template file and line."""

    def __init__(self, source: TemplateSource, line: int, message: str) -> None:
        super().__init__(f"{source.path}:{line}: output declaration: {message}")
        self.path, self.line, self.message = source.path, line, message


@dataclass(frozen=True)
class TemplateProblem:
    """One finding of :func:`check_template`: an error stops a run before its first request."""

    path: Path
    line: int
    message: str
    severity: Literal["error", "warning"] = "error"

    def describe(self) -> str:
        return f"{self.path}:{self.line}: {self.severity}: {self.message}"


def template_dirs(config: PromptConfig) -> list[Path]:
    """The folders templates are looked up in, the override folder first."""
    dirs = [BUNDLED_TEMPLATES_DIR]
    if config.templates_dir is not None:
        override = Path(config.templates_dir)
        if not override.is_dir():
            raise PromptError(f"prompts.templates_dir: {override} is not a folder")
        dirs.insert(0, override)
    return dirs


def available_templates(config: PromptConfig) -> list[str]:
    """Names (without ``.j2``) of the templates the config can render, sorted."""
    names = {
        p.name[: -len(TEMPLATE_SUFFIX)] for d in template_dirs(config) for p in d.glob(f"*{TEMPLATE_SUFFIX}")
    }
    return sorted(names)


def load_template_source(name: str, config: PromptConfig) -> TemplateSource:
    """Find template ``name``: the override folder first, then the bundled package."""
    dirs = template_dirs(config)
    for folder in dirs:
        path = folder / f"{name}{TEMPLATE_SUFFIX}"
        if path.is_file():
            source = path.read_text(encoding="utf-8")
            sha = hashlib.sha256(source.encode("utf-8")).hexdigest()
            return TemplateSource(name, path, source, sha, overridden=folder != BUNDLED_TEMPLATES_DIR)
    raise PromptError(
        f"template '{name}' not found in {', '.join(str(d) for d in dirs)} "
        f"(available: {', '.join(available_templates(config))})"
    )


def jinja_environment(config: PromptConfig) -> jinja2.Environment:
    """Strict undefined, no autoescape, and a test ``startswith``:
    ``memory | selectattr("outcome", "startswith", "rejected")``."""
    loader = jinja2.FileSystemLoader([str(d) for d in template_dirs(config)])
    environment = jinja2.Environment(
        loader=loader, undefined=jinja2.StrictUndefined, keep_trailing_newline=True, autoescape=False
    )
    environment.tests["startswith"] = lambda value, prefix: str(value).startswith(prefix)
    return environment


# ---------------------------------------------------------------------------------------- declarations
_declarations: dict[tuple[str, str], OutputDeclaration | None] = {}
_variable_names: dict[tuple[str, str], frozenset[str]] = {}
_declarations_lock = threading.Lock()


def _declaration(source: TemplateSource) -> OutputDeclaration | None:
    key = (str(source.path), source.sha256)
    with _declarations_lock:
        if key not in _declarations:
            _declarations[key] = read_output_declaration(source)
        return _declarations[key]


def read_output_declaration(source: TemplateSource) -> OutputDeclaration | None:
    """The declaration in the comment that opens ``source`` (None when there is none), checked: a known
    format, the keys it takes, a valid schema or regular expression.

    Raises:
        DeclarationError: naming the file and line.
    """
    match = _DECLARATION.match(source.source)
    if match is None:
        return None
    line = source.source.count("\n", 0, match.start(1)) + 1
    try:
        body = yaml.safe_load(match.group(1))
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = line + (mark.line if mark is not None else 0)
        raise DeclarationError(source, where, f"not YAML ({getattr(error, 'problem', error)})") from None
    output = body.get("output") if isinstance(body, dict) else None
    if not isinstance(output, dict):
        raise DeclarationError(source, line, "expected a mapping under 'output' (format: ...)")
    takes = {
        "bundled": {"parser"},
        "json": {"schema"},
        "regex": {"pattern"},
        "final-line": {"parser", "prefix"},
    }
    fmt = output.get("format")
    if fmt not in takes:
        raise DeclarationError(source, line, f"format {fmt!r} is not one of {', '.join(OUTPUT_FORMATS)}")
    unknown = sorted(set(output) - takes[fmt] - {"format", "instruction"})
    if unknown:
        allowed = ", ".join(sorted(takes[fmt] | {"format", "instruction"}))
        raise DeclarationError(source, line, f"format {fmt} takes no {', '.join(unknown)} (keys: {allowed})")
    for key in ("parser", "pattern", "prefix", "instruction"):
        if key in output and not isinstance(output[key], str):
            raise DeclarationError(source, line, f"'{key}' must be text, got {output[key]!r}")
    schema = output.get("schema")
    if fmt == "json":
        _check_schema(source, line, schema)
    if fmt == "regex":
        if "pattern" not in output:
            raise DeclarationError(source, line, "format regex needs a 'pattern'")
        try:
            compiled = re.compile(output["pattern"])
        except re.error as error:
            raise DeclarationError(source, line, f"pattern is not a regular expression: {error}") from None
        if not compiled.groupindex:
            raise DeclarationError(source, line, "pattern has no named group (?P<field>...)")
    return OutputDeclaration(
        format=fmt,
        parser=output.get("parser"),
        schema=schema,
        pattern=output.get("pattern"),
        prefix=output.get("prefix"),
        instruction=output.get("instruction"),
        line=line,
    )


def _check_schema(source: TemplateSource, line: int, schema: Any) -> None:
    import jsonschema

    if not isinstance(schema, dict) or not isinstance(schema.get("properties"), dict):
        raise DeclarationError(source, line, "format json needs a 'schema' with 'properties'")
    try:
        jsonschema.validators.validator_for(schema).check_schema(schema)
    except jsonschema.SchemaError as error:
        raise DeclarationError(source, line, f"schema is not a JSON schema: {error.message}") from None


# ---------------------------------------------------------------------------------------- reading answers
@dataclass(frozen=True)
class AnswerFields:
    """What a json or regex declaration read from a reply: the fields, or why there are none."""

    fields: dict[str, Any] = field(default_factory=dict)
    problem: str | None = None


def describe_format(declaration: OutputDeclaration) -> str:
    """How to answer, in words for a repair request (``instruction`` when the template gives one)."""
    if declaration.instruction:
        return declaration.instruction
    if declaration.format == "json":
        return "with one JSON object matching this JSON schema: " + json.dumps(
            declaration.schema, sort_keys=True, separators=(",", ":")
        )
    if declaration.format == "regex":
        return f"so that the reply matches the regular expression {declaration.pattern}"
    raise ValueError(f"the {declaration.format} format is described by its bundled parser")


def json_answer(text: str, declaration: OutputDeclaration) -> AnswerFields:
    """The first JSON object in ``text`` (inside a code fence, or from the first ``{`` on), validated
    against the declared schema; its properties are the fields."""
    import jsonschema

    candidates = [m.group(1) for m in _JSON_FENCE.finditer(text or "")] + [text or ""]
    decoder = json.JSONDecoder()
    for candidate in candidates:
        start = candidate.find("{")
        while start != -1:
            try:
                value, _ = decoder.raw_decode(candidate, start)
            except json.JSONDecodeError:
                start = candidate.find("{", start + 1)
                continue
            if not isinstance(value, dict):
                break
            errors = sorted(
                jsonschema.validators.validator_for(declaration.schema)(declaration.schema).iter_errors(
                    value
                ),
                key=lambda e: list(e.absolute_path),
            )
            if errors:
                where = "/".join(str(p) for p in errors[0].absolute_path) or "the object"
                return AnswerFields(
                    problem=f"the JSON answer does not fit the schema at {where}: {errors[0].message}"
                )
            return AnswerFields(fields=value)
    return AnswerFields(problem="the answer holds no JSON object")


def regex_answer(text: str, declaration: OutputDeclaration) -> AnswerFields:
    """The named groups of the declared pattern's first match in ``text`` (groups that did not take part
    are left out)."""
    match = re.search(declaration.pattern or "", text or "")
    if match is None:
        return AnswerFields(problem="the answer does not match the required form")
    return AnswerFields(fields={k: v for k, v in match.groupdict().items() if v is not None})


def final_line(text: str, declaration: OutputDeclaration) -> str:
    """The text after the last ``prefix`` (case-insensitive), else the last non-empty line."""
    if declaration.prefix:
        at = (text or "").lower().rfind(declaration.prefix.lower())
        if at != -1:
            return text[at + len(declaration.prefix) :].strip()
    lines = [line for line in (text or "").splitlines() if line.strip()]
    return lines[-1] if lines else ""


# ---------------------------------------------------------------------------------------- the check
def _template_line(error: BaseException, filename: str) -> int | None:
    """The template line where a render error was raised (Jinja rewrites tracebacks to template lines)."""
    frames = traceback.extract_tb(error.__traceback__)
    lines = [frame.lineno for frame in frames if frame.filename == filename]
    return lines[-1] if lines else None


def _read_names(ast: jinja2.nodes.Template) -> dict[str, int]:
    """{variable name: the first line reading it} of the names the template reads but never sets (a name
    set in one branch only is left to the render) and never tests for being defined."""
    lines: dict[str, int] = {}
    assigned = {  # a name read only where it is tested (``x is defined``) is optional
        test.node.name
        for test in ast.find_all(jinja2.nodes.Test)
        if test.name in ("defined", "undefined") and isinstance(test.node, jinja2.nodes.Name)
    }
    for node in ast.find_all(jinja2.nodes.Name):
        if node.ctx == "load":
            lines.setdefault(node.name, node.lineno)
        else:
            assigned.add(node.name)
    return {name: line for name, line in lines.items() if name not in assigned}


def check_template(
    source: TemplateSource,
    contexts: Sequence[Mapping[str, Any]],
    config: PromptConfig,
    *,
    required_fields: Iterable[str] = (),
    bundled_parsers: Iterable[str] = (),
) -> list[TemplateProblem]:
    """Everything wrong with ``source`` that can be known before a request: a syntax error, a variable no
    context gives (read anywhere, in a branch taken or not), a render error (an attribute a context
    lacks) under any of ``contexts``, an unreadable output declaration, one naming an unknown bundled
    parser or lacking a field of ``required_fields`` (an error), and no declaration (a warning: the
    bundled format of the template's name is used)."""
    problems: list[TemplateProblem] = []
    environment = jinja_environment(config)
    filename = str(source.path)
    try:
        ast = environment.parse(source.source, source.name, filename)
    except jinja2.TemplateSyntaxError as error:
        return [TemplateProblem(source.path, error.lineno or 1, f"syntax error: {error.message}")]
    known = set().union(*(set(c) for c in contexts)) if contexts else set()
    read = _read_names(ast)
    for name in sorted(set(read) - known - set(environment.globals) - _JINJA_NAMES):
        problems.append(TemplateProblem(source.path, read[name], f"undefined variable '{name}'"))
    template = jinja2.Template.from_code(
        environment, environment.compile(source.source, source.name, filename), environment.globals
    )
    seen = {f"'{p.message.split(chr(39))[1]}' is undefined" for p in problems}
    for context in contexts:
        try:
            template.render(**context)
        except jinja2.TemplateError as error:
            message = getattr(error, "message", None) or str(error)
            if message not in seen:
                seen.add(message)
                problems.append(TemplateProblem(source.path, _template_line(error, filename) or 1, message))
    try:
        declaration = source.output
    except DeclarationError as error:
        return [*problems, TemplateProblem(source.path, error.line, f"output declaration: {error.message}")]
    if declaration is None:
        problems.append(
            TemplateProblem(
                source.path,
                1,
                f"no output declaration: answers are read in the bundled '{source.name}' format",
                "warning",
            )
        )
        return problems
    parsers = set(bundled_parsers)
    parser = declaration.parser or source.name
    if declaration.format in ("bundled", "final-line") and parser not in parsers:
        problems.append(
            TemplateProblem(
                source.path,
                declaration.line,
                f"output declaration: no bundled parser '{parser}' (bundled: {', '.join(sorted(parsers))})",
            )
        )
    missing = sorted(set(required_fields) - set(declaration.fields))
    if declaration.format in ("json", "regex") and missing:
        problems.append(
            TemplateProblem(
                source.path,
                declaration.line,
                f"output declaration: the {declaration.format} answer lacks the field(s) "
                f"{', '.join(missing)} the '{source.name}' decision needs",
            )
        )
    return problems
