"""Large payloads from Zenoh's shared-memory provider.

Zenoh carries a payload zero-copy between processes on one host only when it was allocated from an
SHM provider (``zenoh.shm``); plain bytes are copied into its transport even with shared memory on
(DESIGN.md, "Zenoh facts"). :class:`ShmPayloads` puts every encoded payload at or over
``threshold_bytes`` into a provider's buffer: service replies and publications
(``services/common/service.py``) and client requests (``services/common/client.py``). To another
host, or to a peer without shared memory, Zenoh sends the same buffer as ordinary bytes. A full
pool, a payload larger than it, or shared memory off (here or in the Zenoh config) means plain
bytes, which always work.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import zenoh
import zenoh.shm as zshm

from services.common.zerror import zenoh_message

log = logging.getLogger("hitl.shm")


@dataclass(frozen=True)
class ShmSettings:
    """When a payload goes through shared memory."""

    enabled: bool = True
    """Use the SHM provider (it also needs Zenoh's ``transport/shared_memory/enabled``, on by default)."""
    threshold_bytes: int = 64 * 1024
    """[choice] Payloads of at least this size come from the provider: an allocation costs about as
    much as copying a few tens of kB, and everything large here (frames, clouds, masks) is 0.3 to
    4 MB, everything small (commands, state, grasps) under 10 kB."""
    pool_bytes: int = 64 * 1024 * 1024
    """[choice] The provider's pool per process, allocated on first use: a 5-frame burst at 640x480
    (10.5 MB) three times over, with room for the buffers receivers still hold."""

    def __post_init__(self) -> None:
        if not 0 <= self.threshold_bytes <= 1 << 30:
            raise ValueError(f"threshold_bytes must be 0 to 1 GiB, got {self.threshold_bytes!r}")
        if not 1 << 20 <= self.pool_bytes <= 1 << 34:
            raise ValueError(f"pool_bytes must be 1 MiB to 16 GiB, got {self.pool_bytes!r}")


def zenoh_shm_enabled(config: zenoh.Config) -> bool:
    """Whether a Zenoh config has shared memory on (Zenoh's default: on)."""
    try:
        return config.get_json("transport/shared_memory/enabled") != "false"
    except Exception:  # a config without the key: Zenoh's default
        return True


class ShmPayloads:
    """Encoded payloads as Zenoh payloads: a provider's buffer when large, else the bytes."""

    def __init__(self, settings: ShmSettings = ShmSettings(), zenoh_shm: bool = True) -> None:
        self.settings = settings
        self.active = settings.enabled and zenoh_shm
        self._provider: zshm.ShmProvider | None = None
        self._lock = threading.Lock()
        self.shm_payloads = 0
        """Payloads sent from shared memory (for tests and logs)."""

    def payload(self, data: bytes) -> bytes | zenoh.ZBytes:
        size = len(data)
        if not self.active or size < self.settings.threshold_bytes or size > self.settings.pool_bytes:
            return data
        try:
            # Exact size, 1-byte alignment: the buffer is the payload, no padding after it. Collect
            # the buffers receivers have dropped, then defragment, before giving up on the pool.
            buffer = self._pool().alloc((size, zshm.AllocAlignment.ALIGN_1_BYTE),
                                        zshm.GarbageCollect(zshm.Defragment()))
        except zenoh.ZError as exc:  # the pool is full of buffers receivers still hold
            log.debug("shared memory pool full (%s): %d B sent as bytes", zenoh_message(exc), size)
            return data
        buffer[:] = data
        self.shm_payloads += 1
        return zenoh.ZBytes(buffer)

    def _pool(self) -> zshm.ShmProvider:
        with self._lock:
            if self._provider is None:
                try:
                    self._provider = zshm.ShmProvider.default_backend(self.settings.pool_bytes)
                except zenoh.ZError as exc:  # no /dev/shm, or too small: bytes from now on
                    self.active = False
                    log.warning("no shared memory provider (%s): large payloads go as bytes", zenoh_message(exc))
                    raise
            return self._provider


#: The process's payloads for callers without a service of their own (``call()``'s default).
DEFAULT = ShmPayloads()
