"""Server settings: one frozen object from the environment and the command line.

A fresh install with nothing configured starts on an embedded default: data in
``~/.local/share/gaitdash`` (or ``$GAITDASH_DATA_DIR``), SQLite in it, 127.0.0.1:8000.
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

__all__ = ["Settings"]

_MIB = 1024 * 1024


def _default_data_dir(env: Mapping[str, str]) -> Path:
    base = env.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "gaitdash"


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Settings:
    """Everything the server is told. Refuses unsafe values in ``__post_init__``.

    Attributes:
        data_dir: where the database (SQLite), artifacts and temporary uploads live.
        database_url: SQLAlchemy URL; default SQLite in ``data_dir`` (``DATABASE_URL``).
        host, port: where uvicorn listens. Anything but loopback needs ``allow_remote``
            (this server speaks plain HTTP; TLS belongs to a reverse proxy).
        serial_port, xbee_mode: the live source ("at", "api1", "api2").
        max_upload_bytes: enforced while the body streams in. Default 512 MiB (a ten-minute
            seven-module CSV is ≈ 100 MB).
        seed_demo: on an empty database, add the synthetic demo session.
        analysis_workers: threads for analyses (the numba kernel releases the GIL).
        series_workers, series_queue: processes that decimate the plots' series (apart from
            the server's, so health, sign-in and revocation answer while they work), and how
            many windows may wait for them before the next is answered 503.
        series_cache_mib, analysis_cache_mib: byte budgets of what the series path keeps:
            finished series JSON (in the server), the stored analyses' arrays read from
            their files (in each series worker, and in the server for the 3D view and the
            exports).
        public_origin: the origin browsers see (``https://gait.example.org``) when the server
            sits behind a TLS proxy; requests and WebSockets from any other Origin are
            refused. Empty: the bind address (and, on loopback, ``localhost`` / ``127.0.0.1``)
            is the origin accepted — never the request's own ``Host`` (``app.origins``); a
            wildcard bind then refuses to start.
        upload_rate, upload_concurrent: per principal, at most COUNT uploads per SECONDS
            (``"60/600"``) and this many at once; more answer 429 with ``Retry-After``.
        filter_form: the stage-1 filter analyses use: ``"extended"`` (the paper's double
            stage with rest bias estimation, inertial-frame inclination and magnetic
            disturbance rejection — ``fusion.FilterSettings.extended()``; BROAD 1.76° vs
            4.26° undisturbed) or ``"paper"`` (the plain form, ``FilterSettings()``). Each
            analysis stores the settings it used. The live view runs the plain form.
        login_failures: per user name, at most COUNT failed sign-ins per SECONDS (``"5/900"``;
            four times that per client address); further attempts answer 429 until the
            oldest failure is that old.
        dev_docs: serve FastAPI's Swagger UI at ``/docs`` (development only: it loads its
            script from a CDN and runs an inline one). ``/openapi.json`` is always served.
        trusted_proxies: addresses or networks (``"127.0.0.1, 10.0.0.0/8"``) of reverse
            proxies whose ``X-Forwarded-For`` names the client (``app.forwarded``); empty
            (the default): no header is believed, the connection's peer is the client.
    """

    data_dir: Path
    database_url: str = ""
    host: str = "127.0.0.1"
    port: int = 8000
    serial_port: str | None = None
    xbee_mode: str = "at"
    max_upload_bytes: int = 512 * _MIB
    seed_demo: bool = True
    analysis_workers: int = 1
    series_workers: int = 1
    series_queue: int = 64
    series_cache_mib: int = 64
    analysis_cache_mib: int = 256
    allow_remote: bool = False
    public_origin: str = ""
    dev_docs: bool = False
    upload_rate: str = "60/600"
    upload_concurrent: int = 2
    login_failures: str = "5/900"
    filter_form: str = "extended"
    trusted_proxies: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "data_dir", Path(self.data_dir).expanduser().resolve())
        if not self.database_url:
            object.__setattr__(self, "database_url",
                               f"sqlite:///{self.data_dir / 'gaitdash.db'}")
        if not _is_loopback(self.host) and not self.allow_remote:
            raise ValueError(f"refusing to listen on {self.host}: plain HTTP there would "
                             "carry passwords and patient data in clear; stay on 127.0.0.1 "
                             "behind a TLS proxy (docs/security.md), or set "
                             "GAITDASH_ALLOW_REMOTE=1 if the network in between is yours")
        if not 0 < self.port < 65536:
            raise ValueError(f"port {self.port} out of range")
        if self.xbee_mode not in ("at", "api1", "api2"):
            raise ValueError(f"xbee_mode must be at, api1 or api2, not {self.xbee_mode!r}")
        if self.max_upload_bytes <= 0:
            raise ValueError("max_upload_bytes must be positive")
        from app.ratelimit import parse_rate

        parse_rate(self.upload_rate)
        parse_rate(self.login_failures)
        if self.filter_form not in ("extended", "paper"):
            raise ValueError(f"filter_form must be 'extended' or 'paper', not "
                             f"{self.filter_form!r}")
        if self.upload_concurrent < 1:
            raise ValueError("upload_concurrent must be ≥ 1")
        if self.analysis_workers < 1:
            raise ValueError("analysis_workers must be ≥ 1")
        if self.series_workers < 1 or self.series_queue < 1:
            raise ValueError("series_workers and series_queue must be ≥ 1")
        if self.series_cache_mib < 0 or self.analysis_cache_mib < 0:
            raise ValueError("series_cache_mib and analysis_cache_mib must be ≥ 0")
        from app.forwarded import parse_networks
        from app.origins import allowed_origins

        object.__setattr__(self, "_proxies", parse_networks(self.trusted_proxies))
        object.__setattr__(self, "_origins", allowed_origins(self.host, self.port,
                                                             self.public_origin))

    @property
    def proxies(self) -> Any:
        """:attr:`trusted_proxies` parsed (``app.forwarded.Networks``)."""
        return self._proxies  # type: ignore[attr-defined]

    @property
    def origins(self) -> tuple[str, ...]:
        """The origins a browser's changes may come from (``app.origins``): the public
        origin, else the bind address and its loopback equivalents; the canonical first."""
        return self._origins  # type: ignore[attr-defined]

    def filter_settings(self) -> Any:
        """The ``fusion.FilterSettings`` of :attr:`filter_form`."""
        from fusion import FilterSettings

        return FilterSettings.extended() if self.filter_form == "extended" \
            else FilterSettings()

    @property
    def tmp_dir(self) -> Path:
        return self.data_dir / "tmp"

    @property
    def artifact_dir(self) -> Path:
        return self.data_dir / "artifacts"

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides: Any) -> Settings:
        """Settings from ``GAITDASH_*`` / ``DATABASE_URL``; keyword overrides (the CLI) win."""
        env = os.environ if env is None else env
        kw: dict[str, Any] = {
            "data_dir": Path(env.get("GAITDASH_DATA_DIR") or _default_data_dir(env)),
            "database_url": env.get("DATABASE_URL", ""),
            "host": env.get("GAITDASH_HOST", "127.0.0.1"),
            "port": int(env.get("GAITDASH_PORT", "8000")),
            "serial_port": env.get("GAITDASH_SERIAL_PORT") or None,
            "xbee_mode": env.get("GAITDASH_XBEE_MODE", "at"),
            "max_upload_bytes": int(env.get("GAITDASH_MAX_UPLOAD_BYTES", str(512 * _MIB))),
            "seed_demo": env.get("GAITDASH_SEED_DEMO", "1") not in ("0", "false", "no"),
            "allow_remote": env.get("GAITDASH_ALLOW_REMOTE", "0") in ("1", "true", "yes"),
            "public_origin": env.get("GAITDASH_PUBLIC_ORIGIN", "").rstrip("/"),
            "dev_docs": env.get("GAITDASH_DEV_DOCS", "0") in ("1", "true", "yes"),
            "upload_rate": env.get("GAITDASH_UPLOAD_RATE", "60/600"),
            "upload_concurrent": int(env.get("GAITDASH_UPLOAD_CONCURRENT", "2")),
            "login_failures": env.get("GAITDASH_LOGIN_FAILURES", "5/900"),
            "filter_form": env.get("GAITDASH_FILTER", "extended"),
            "series_workers": int(env.get("GAITDASH_SERIES_WORKERS", "1")),
            "series_queue": int(env.get("GAITDASH_SERIES_QUEUE", "64")),
            "series_cache_mib": int(env.get("GAITDASH_SERIES_CACHE_MIB", "64")),
            "analysis_cache_mib": int(env.get("GAITDASH_ANALYSIS_CACHE_MIB", "256")),
            "trusted_proxies": env.get("GAITDASH_TRUSTED_PROXIES", ""),
        }
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kw)

    def with_(self, **changes: Any) -> Settings:
        return replace(self, **changes)
