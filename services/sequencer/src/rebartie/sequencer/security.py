"""API keys for the job endpoints: bearer tokens, compared in constant time.

With no key configured the API is open (the local default: `rebartie serve` on loopback);
with keys, every `/jobs` call needs `Authorization: Bearer <key>` or gets 401. Health
probes and the OpenAPI document stay open. Keys are kept only as SHA-256 digests, and a
token is compared with every one of them, so neither a key's length nor its position
shows in the time an answer takes.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable
from pathlib import Path

from rebartie.sequencer.settings import SequencerSettings, check_api_key
from rebartie.shared.errors import RebartieError

BEARER_HINT = "send the header `Authorization: Bearer <API key>`"


class ApiKeyFileError(RebartieError):
    """The API key file cannot be read or holds a bad key."""


def _digest(key: str) -> bytes:
    return hashlib.sha256(key.encode()).digest()


class ApiKeys:
    """The accepted keys; `refusal(token)` says why a request is refused, or None."""

    def __init__(self, keys: Iterable[str] = ()) -> None:
        self._digests = tuple(_digest(key) for key in keys)

    @classmethod
    def from_settings(cls, settings: SequencerSettings) -> ApiKeys:
        """The keys of `settings.api_keys` and of `settings.api_keys_file`."""
        keys = [key.get_secret_value() for key in settings.api_keys]
        if settings.api_keys_file is not None:
            keys += read_key_file(settings.api_keys_file)
        return cls(keys)

    @property
    def required(self) -> bool:
        """Whether requests need a key at all."""
        return bool(self._digests)

    def accepts(self, token: str | None) -> bool:
        """Whether `token` is one of the keys (always, when none is configured)."""
        if not self._digests:
            return True
        if token is None:
            return False
        digest = _digest(token)
        matched = False
        for known in self._digests:  # no early exit: every key costs the same
            matched |= hmac.compare_digest(known, digest)
        return matched

    def refusal(self, token: str | None) -> str | None:
        """Why a request with bearer `token` (None: no bearer header) is refused, or None."""
        if self.accepts(token):
            return None
        if token is None:
            return f"an API key is required: {BEARER_HINT}"
        return "the API key is not valid"


def read_key_file(path: Path) -> list[str]:
    """The keys in `path`, one a line (blank lines and `#` comments skipped)."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise ApiKeyFileError(f"cannot read the API key file {path}: {error}") from None
    keys = [line.strip() for line in lines]
    keys = [key for key in keys if key and not key.startswith("#")]
    for number, key in enumerate(keys):
        try:
            check_api_key(key, f"{path}: key {number + 1}")
        except ValueError as error:
            raise ApiKeyFileError(str(error)) from None
    return keys
