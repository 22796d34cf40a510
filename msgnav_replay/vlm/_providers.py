"""Embedded local providers: models named ``local/<name>`` answered by Python code.

The client asks a local model through :func:`complete_locally` where it would send a remote model's
request through litellm, with the same messages, so local providers travel the same render, cache and
parse path as any VLM and answer in the same text format; litellm's HTTP stack is never loaded for them.
A provider is any object with ``complete(messages: list[dict], request: ProviderRequest) -> str``, and
may declare as class attributes a ``label`` (how reports name it), a ``version`` (part of the reply cache
key: bump it when the answers change) and ``sees_ground_truth`` (True only for a provider that is given
ground truth, such as an oracle: the one place that decides who may see it, :func:`provider_info`).

A provider receives its :class:`ProviderRequest` beside the messages (``provider.complete(messages,
request)``); remote models receive messages only.

Providers are found by name: ``register_local_provider`` first, then the entry point group
``msgnav_replay.vlm`` (entry ``local/<name> = module:Class``; the class is built with no arguments).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Protocol

from ._accounting import count_prompt_tokens, count_text_tokens, local_prompt_tokens, local_text_tokens

LOCAL_PREFIX = "local/"
ENTRY_POINT_GROUP = "msgnav_replay.vlm"


@dataclass(frozen=True)
class ProviderRequest:
    """What an embedded provider reads besides the messages: the question and the caller's context."""

    template: str
    """The prompt template's name."""
    variables: dict[str, Any]
    """The template variables (``RenderedPrompt.context``)."""
    context: Any = None
    """The caller's typed context record (a dataclass instance), or None."""

    def key_material(self) -> dict[str, Any]:
        """The request as plain JSON values (a dataclass context as ``dataclasses.asdict`` gives it): the
        reply cache key covers it, since it changes a local provider's answer."""
        context = self.context
        if dataclasses.is_dataclass(context) and not isinstance(context, type):
            context = plain_values(context)
        return {"template": self.template, "variables": self.variables, "context": context}


def plain_values(value: Any) -> Any:
    """``dataclasses.asdict`` for what is then written as JSON: dataclasses as dicts of their fields, lists,
    tuples and dicts converted item by item, without ``asdict``'s deep copy of every other value (a key's
    material is read once, never changed), which took most of a cached step's time."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain_values(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, list | tuple):
        return [plain_values(item) for item in value]
    if isinstance(value, dict):
        return {key: plain_values(item) for key, item in value.items()}
    return value


class LocalProvider(Protocol):
    def complete(self, messages: list[dict[str, Any]], request: ProviderRequest) -> str:
        """The answer text for ``messages``, in the prompt's answer format."""
        ...


@dataclass(frozen=True)
class ProviderInfo:
    """What a model declares about itself, read without building it."""

    model: str
    label: str
    """How reports name it (a local provider's ``label``, else the model id)."""
    local: bool
    version: str | None = None
    """A local provider's answer-rules version (part of the reply cache key)."""
    sees_ground_truth: bool = False
    """The provider is given ground truth (an oracle). False for every remote model."""
    token_encoding: str | None = None
    """A local provider's tiktoken encoding, when litellm counts its tokens with one (``cl100k_base`` for a
    model name it does not know): its replies are then counted as litellm would, without importing it."""


class LocalProviderError(RuntimeError):
    """A local provider that cannot be found or built, or that failed while answering (not retried)."""


_factories: dict[str, Callable[[], LocalProvider]] = {}
_instances: dict[str, LocalProvider] = {}
_registry_lock = threading.Lock()


def is_local_model(model: str) -> bool:
    return model.startswith(LOCAL_PREFIX)


def _short_name(name: str) -> str:
    return name[len(LOCAL_PREFIX) :] if name.startswith(LOCAL_PREFIX) else name


def register_local_provider(name: str, factory: Callable[[], LocalProvider]) -> None:
    """Make ``local/<name>`` answer with ``factory()`` (built once, on first use). Replaces an earlier one."""
    short = _short_name(name)
    with _registry_lock:
        _factories[short] = factory
        _instances.pop(short, None)


def unregister_local_provider(name: str) -> None:
    short = _short_name(name)
    with _registry_lock:
        _factories.pop(short, None)
        _instances.pop(short, None)


def _entry_point_factory(short: str) -> Callable[[], LocalProvider] | None:
    for entry in entry_points(group=ENTRY_POINT_GROUP):
        if entry.name == LOCAL_PREFIX + short:
            try:
                return entry.load()
            except Exception as error:  # any import failure of a plugin is reported the same way
                raise LocalProviderError(
                    f"local provider '{entry.name}' ({entry.value}) cannot be loaded: {error}"
                ) from error
    return None


def local_provider_names() -> list[str]:
    """``local/<name>`` for registered and entry-point providers, sorted."""
    with _registry_lock:
        names = {LOCAL_PREFIX + short for short in _factories}
    names.update(e.name for e in entry_points(group=ENTRY_POINT_GROUP) if e.name.startswith(LOCAL_PREFIX))
    return sorted(names)


def _factory(short: str) -> Callable[[], LocalProvider]:
    with _registry_lock:
        factory = _factories.get(short)
    if factory is None:
        factory = _entry_point_factory(short)
        if factory is not None:  # entry points are slow to scan: remember the one found
            with _registry_lock:
                factory = _factories.setdefault(short, factory)
    if factory is None:
        raise LocalProviderError(
            f"no local provider '{LOCAL_PREFIX}{short}' "
            f"(known: {', '.join(local_provider_names()) or 'none'})"
        )
    return factory


def get_local_provider(name: str) -> LocalProvider:
    """The provider instance for ``local/<name>`` (or ``<name>``), built once per process."""
    short = _short_name(name)
    with _registry_lock:
        if short in _instances:
            return _instances[short]
    factory = _factory(short)
    try:
        provider = factory()
    except Exception as error:  # a provider's constructor may fail in any way
        raise LocalProviderError(
            f"local provider '{LOCAL_PREFIX}{short}' cannot be built: {error}"
        ) from error
    with _registry_lock:
        return _instances.setdefault(short, provider)


def provider_info(model: str) -> ProviderInfo:
    """What ``model`` declares: for ``local/<name>``, its factory's (class's) ``label``, ``version`` and
    ``sees_ground_truth`` attributes, read without building it; a remote model declares nothing and never
    sees ground truth.

    Raises:
        LocalProviderError: ``local/<name>`` names no provider.
    """
    if not is_local_model(model):
        return ProviderInfo(model=model, label=model, local=False)
    factory = _factory(_short_name(model))
    version = getattr(factory, "version", None)
    return ProviderInfo(
        model=model,
        label=str(getattr(factory, "label", model)),
        local=True,
        version=None if version is None else str(version),
        sees_ground_truth=getattr(factory, "sees_ground_truth", False) is True,
        token_encoding=getattr(factory, "token_encoding", None),
    )


def model_prompt_tokens(model: str, messages: list[dict[str, Any]]) -> int:
    """Tokens of ``messages`` as a call to ``model`` is counted: by a local provider's declared
    ``token_encoding`` (``_accounting.local_prompt_tokens``, no litellm), else by litellm's counter."""
    encoding = provider_info(model).token_encoding
    counted = local_prompt_tokens(encoding, messages) if encoding else None
    return count_prompt_tokens(model, messages) if counted is None else counted


@dataclass(frozen=True)
class LocalReply:
    """A local provider's answer and its token counts (litellm's counter: as a server would report them)."""

    text: str
    tokens_in: int
    tokens_out: int


def complete_locally(
    model: str, messages: list[dict[str, Any]], request: ProviderRequest, *, token_encoding: str | None = None
) -> LocalReply:
    """Ask the provider of ``local/<name>`` ``model``: the client's request for a local model, in place of a
    litellm completion (the same messages, the reply counted as litellm counts it: by ``token_encoding``
    where the provider declares one, ``_accounting.local_prompt_tokens``, else by litellm's counter).

    Raises:
        LocalProviderError: no such provider, or it failed or returned no text (never retried: a
            deterministic provider fails the same way again).
    """
    provider = get_local_provider(model)
    try:
        text = provider.complete(messages, request)
    except Exception as error:  # a provider may fail in any way
        raise LocalProviderError(f"local provider '{model}' failed: {error}") from error
    if not isinstance(text, str):
        raise LocalProviderError(f"local provider '{model}' returned {type(text).__name__}, not str")
    tokens_in = local_prompt_tokens(token_encoding, messages) if token_encoding else None
    tokens_out = local_text_tokens(token_encoding, text) if token_encoding else None
    return LocalReply(
        text,
        count_prompt_tokens(model, messages) if tokens_in is None else tokens_in,
        count_text_tokens(model, text) if tokens_out is None else tokens_out,
    )
