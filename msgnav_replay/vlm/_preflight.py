"""Whether a model can be asked at all: checked before a run spends anything, and watched during it.

Before the first episode, :func:`check_model` checks what can be checked without a billed request:

1. the provider is known: a registered ``local/<name>`` provider, else a provider litellm knows
   (``litellm.get_llm_provider``);
2. its credentials are present (``vlm.api_key_env`` if set, else the variables
   ``litellm.validate_environment`` names; an ``openai/`` model at an ``api_base`` needs none);
3. its endpoint answers: ``GET <base>/models`` (the OpenAI-compatible model list, free) where the base is
   ``api_base`` or the OpenAI-compatible base litellm knows for the provider; refused (connection,
   HTTP 401 or 403), unresolvable or silent for ``PREFLIGHT_TIMEOUT_S`` fails, any other answer passes.

Local providers are checked by step 1 only, and a ``read-only`` cache, which never sends a request, skips
steps 2 and 3. A failure is one :class:`ModelUnavailableError` line naming the cause and the fix.

During a run, :func:`unrecoverable_reason` tells the errors that retrying cannot mend (authentication,
permission, unknown model, missing credentials, connection refused) and :class:`FailureStreak` counts them
across the clients of a process: ``limit`` of them in a row, with no answered request between, raise
:class:`VLMUnrecoverableError`, which stops the run.
"""

from __future__ import annotations

import difflib
import os
import socket
import threading
import urllib.error
import urllib.request

from ..config import DEFAULT_STOP_AFTER, VLMConfig
from ._litellm import load_litellm
from ._providers import LocalProviderError, is_local_model, local_provider_names, provider_info

PREFLIGHT_TIMEOUT_S = 10.0
"""How long the endpoint check waits for an answer (s)."""
OPENAI_BASE = "https://api.openai.com/v1"
READ_ONLY_HINT = "a run answered wholly from the reply cache needs none: --cache read-only"


class ModelUnavailableError(RuntimeError):
    """The model cannot be asked; the message is one line: the cause and the fix."""


class VLMUnrecoverableError(BaseException):
    """Requests failed ``limit`` times in a row in a way retrying cannot mend: the run must stop.

    A BaseException, as KeyboardInterrupt is, so that the replay's per-subtask ``except Exception`` (record
    the failure, go on) lets it through, for the same reason asyncio.CancelledError is one. The message is
    the one line of :class:`ModelUnavailableError`; it is the only argument, so it crosses processes."""


def check_model(config: VLMConfig) -> None:
    """Steps 1-3 of the module docstring for ``config.model``.

    Raises:
        ModelUnavailableError: the provider is unknown, a credential is missing, or the endpoint refused.
    """
    if is_local_model(config.model):
        try:
            provider_info(config.model)
        except LocalProviderError as error:
            raise ModelUnavailableError(f"--model {config.model}: {error}") from None
        return
    try:
        _, provider, provider_key, provider_base = load_litellm().get_llm_provider(
            config.model, api_base=config.api_base
        )
    except Exception:  # litellm raises BadRequestError, or others for malformed ids
        raise ModelUnavailableError(unknown_provider_message(config.model)) from None
    if config.cache_policy == "read-only":
        return
    _check_credentials(config, provider)
    base = config.api_base or provider_base or (OPENAI_BASE if provider == "openai" else None)
    if base is not None:
        _check_endpoint(config, base, _api_key(config, provider, provider_key))


def unknown_provider_message(model: str) -> str:
    """'--model X: unknown provider P' with the closest provider names litellm knows, and the local ones."""
    provider = model.split("/", 1)[0] if "/" in model else model
    known = [str(getattr(p, "value", p)) for p in load_litellm().provider_list]  # LlmProviders members
    close = difflib.get_close_matches(provider, known, n=3)
    hint = f" (did you mean {' or '.join(close)}?)" if close else ""
    return (
        f"--model {model}: litellm knows no provider '{provider}'{hint}; a model id is PROVIDER/NAME, "
        f"e.g. openai/gpt-4o-2024-08-06, or one of {', '.join(local_provider_names())}"
    )


def _check_credentials(config: VLMConfig, provider: str) -> None:
    if config.api_key_env:
        if not os.environ.get(config.api_key_env):
            raise ModelUnavailableError(
                f"--model {config.model}: ${config.api_key_env} (vlm.api_key_env) is not set: "
                f"export {config.api_key_env}=... ({READ_ONLY_HINT})"
            )
        return
    if provider == "openai" and config.api_base:
        return  # a local OpenAI-compatible server needs no key (the client sends a placeholder)
    missing = load_litellm().validate_environment(config.model, api_base=config.api_base)["missing_keys"]
    if missing:
        names = " or ".join(f"${name}" for name in missing)
        raise ModelUnavailableError(
            f"--model {config.model}: {names} is not set: export {missing[0]}=... "
            f"or name your variable with --set vlm.api_key_env=NAME ({READ_ONLY_HINT})"
        )


def _api_key(config: VLMConfig, provider: str, provider_key: str | None) -> str | None:
    """The key the client's requests carry: ``vlm.api_key_env``'s, else the provider's."""
    if config.api_key_env:
        return os.environ.get(config.api_key_env)
    if provider == "openai":
        return os.environ.get("OPENAI_API_KEY")
    return provider_key


def key_hint(config: VLMConfig) -> str:
    """Where the key comes from, for a message: ``$NAME`` or the provider's usual variable."""
    if config.api_key_env:
        return f"${config.api_key_env}"
    return "$OPENAI_API_KEY" if config.model.startswith("openai/") else "the provider's API key variable"


def _check_endpoint(config: VLMConfig, base: str, api_key: str | None) -> None:
    """``GET <base>/models`` with the run's key: raise for a refusal, pass for any other answer."""
    url = base.rstrip("/") + "/models"
    headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
    request = urllib.request.Request(url, headers=headers, method="GET")
    timeout_s = min(PREFLIGHT_TIMEOUT_S, config.timeout_s)
    try:
        with urllib.request.urlopen(request, timeout=timeout_s):
            return
    except urllib.error.HTTPError as error:
        reason = _status_reason(config, error.code, url)
        if reason is not None:
            raise ModelUnavailableError(reason) from None
    except urllib.error.URLError as error:
        raise ModelUnavailableError(_connection_reason(config, base, error.reason)) from None
    except TimeoutError:
        raise ModelUnavailableError(
            f"--model {config.model}: {url} did not answer within {timeout_s:g} s: "
            "is the server up and --api-base right?"
        ) from None
    except OSError as error:
        raise ModelUnavailableError(_connection_reason(config, base, error)) from None


def _status_reason(config: VLMConfig, status: int, where: str) -> str | None:
    """The line for a refused key (HTTP 401) or permission (HTTP 403) at ``where``; else None."""
    if status == 401:
        return f"--model {config.model}: {where} refused the API key (HTTP 401): check {key_hint(config)}"
    if status == 403:
        return (
            f"--model {config.model}: {where} denied permission (HTTP 403): "
            f"the key in {key_hint(config)} may not use this model"
        )
    return None


def _connection_reason(config: VLMConfig, base: str, cause: object) -> str:
    if isinstance(cause, ConnectionRefusedError):
        return (
            f"--model {config.model}: {base} refused the connection: is the server running, "
            "and is --api-base right?"
        )
    if isinstance(cause, socket.gaierror):
        return f"--model {config.model}: the host of {base} is not known ({cause.strerror}): check --api-base"
    return f"--model {config.model}: cannot reach {base} ({cause})"


def error_chain(error: BaseException) -> list[BaseException]:
    """The error, its cause, the cause's cause... (``__cause__``, else ``__context__``), each once."""
    chain: list[BaseException] = []
    current: BaseException | None = error
    while current is not None and current not in chain:
        chain.append(current)
        current = current.__cause__ or current.__context__
    return chain


def unrecoverable_reason(error: BaseException, config: VLMConfig) -> str | None:
    """The one-line cause and fix of a request error that retrying cannot mend; None for any other.

    Unrecoverable: HTTP 401 (authentication), 403 (permission), 404 (unknown model) by the status code
    litellm keeps (it reports a 403 as a plain APIError), a refused connection, and an OpenAI client that
    refuses to send (missing credentials: an ``openai.OpenAIError`` that is no ``APIError``); litellm
    reports the last two as a retryable InternalServerError."""
    where = config.api_base or config.model.split("/", 1)[0]
    status = getattr(error, "status_code", None)
    if status == 404:
        return f"--model {config.model}: {where} does not serve this model (HTTP 404): check --model" + (
            " and --api-base" if config.api_base else ""
        )
    if status in (401, 403):
        return _status_reason(config, status, where)
    chain = error_chain(error)
    if any(isinstance(link, ConnectionRefusedError) for link in chain):
        return _connection_reason(config, where, ConnectionRefusedError())
    import openai  # only a remote request fails so: it is loaded already

    client_side = next((link for link in chain if type(link) is openai.OpenAIError), None)
    if client_side is not None:
        first_sentence = str(client_side).split(".")[0]
        return (
            f"--model {config.model}: the client cannot send a request ({first_sentence}): "
            f"check {key_hint(config)}"
        )
    return None


class FailureStreak:
    """Requests in a row, across the clients of this process, that failed unrecoverably; an answered
    request (or a new run) ends the streak. Thread-safe."""

    def __init__(self, limit: int = DEFAULT_STOP_AFTER) -> None:
        self.limit = limit
        self.count = 0
        self._lock = threading.Lock()

    def failed(self, reason: str) -> None:
        """Count one failure; raise :class:`VLMUnrecoverableError` when it makes ``limit`` in a row."""
        with self._lock:
            self.count += 1
            if self.count < self.limit:
                return
            count, self.count = self.count, 0
        raise VLMUnrecoverableError(f"{reason} ({count} in a row)")

    def reset(self) -> None:
        with self._lock:
            self.count = 0


UNRECOVERABLE_STREAK = FailureStreak()
"""The process's streak: every client counts into it (each episode has its own client)."""


def stop_after_unrecoverable(limit: int) -> None:
    """Make ``limit`` unrecoverable failures in a row (at least 1) stop the run; the count so far stays."""
    UNRECOVERABLE_STREAK.limit = max(1, int(limit))
