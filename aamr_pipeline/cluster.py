"""The batch's Dask cluster: a LocalCluster of its own (TLS with credentials made for it
alone, no HTTP route served but Dask's dashboard when asked for), or a client of a
running scheduler, its address and its answer checked first (TLS files: TlsFiles)."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from .errors import DataError

SCHEDULER_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


@dataclass(frozen=True)
class TlsFiles:
    """The client's TLS files for a scheduler that requires them (PEM): the CA that
    signed the scheduler's certificate, and the client's certificate and key."""

    ca_file: Path
    cert: Path
    key: Path

    def security(self):
        import ssl

        from distributed.security import Security

        for f in (self.ca_file, self.cert, self.key):
            if not Path(f).is_file():
                raise DataError(f"{f}: missing (a TLS file for the scheduler)")
        # Read here, so that a file that is no PEM is named (the connection would fail
        # with the scheduler's address and an OpenSSL code).
        try:
            ctx = ssl.create_default_context(cafile=str(self.ca_file))
        except (ssl.SSLError, OSError, ValueError) as err:
            raise DataError(f"{self.ca_file}: not a CA certificate in PEM ({err})") from None
        try:
            ctx.load_cert_chain(str(self.cert), str(self.key), password=lambda: b"")
        except (ssl.SSLError, OSError, ValueError) as err:
            raise DataError(
                f"{self.cert}, {self.key}: not a client certificate and its key in PEM ({err})"
            ) from None
        return Security(
            tls_ca_file=str(self.ca_file),
            tls_client_cert=str(self.cert),
            tls_client_key=str(self.key),
            require_encryption=True,
        )


DASHBOARD_ADDRESS = "127.0.0.1:8787"


def local_cluster(workers: int, dashboard: bool = False):
    """A LocalCluster of ``workers`` single-threaded processes on 127.0.0.1 that speaks
    TLS with credentials made for it alone (distributed.Security.temporary): no other
    process can submit work to it. Without ``dashboard`` the scheduler's and the workers'
    HTTP servers (which Dask always starts, on a free port of 127.0.0.1) serve no route,
    so they tell nothing (404); with it, Dask's
    dashboard (which needs Bokeh) is served on 127.0.0.1:8787, or on a free port when that
    one is taken (``cluster.dashboard_link``). Returns (cluster, client)."""
    import dask
    from dask.distributed import Client, LocalCluster
    from distributed.security import Security

    if dashboard:
        try:
            import bokeh  # noqa: F401
        except ImportError:
            raise DataError(
                "--dashboard: Dask's dashboard needs Bokeh (pip install 'aamr-pipeline[dashboard]')"
            ) from None
    address = DASHBOARD_ADDRESS if dashboard else "127.0.0.1:0"
    sec = Security.temporary()
    # Dask's nannies start their workers with MALLOC_TRIM_THRESHOLD_=65536, which makes
    # glibc hand every freed block back to the system at once: a stage's large arrays
    # then fault their pages in again each time (one 300 m `aamr run` 32 s instead of
    # 20 s, system time 19.7 s instead of 3.1 s). The workers keep glibc's own policy.
    settings: dict = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
    if not dashboard:
        # The scheduler and the workers still listen for HTTP (Dask always starts the
        # server), but with no route: no identity, worker list, logs or call stacks to
        # anyone who asks, only 404.
        settings |= {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
    with dask.config.set(settings):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            protocol="tls://",
            security=sec,
            dashboard_address=address if dashboard else None,
            scheduler_kwargs={"dashboard": dashboard, "dashboard_address": address},
        )
    return cluster, Client(cluster, security=sec)


def connect(address: str, timeout_s: float = 5.0, tls: TlsFiles | None = None):
    """A client of the Dask scheduler at ``address`` (scheme://host:port), refused with
    one message when the address is malformed or nothing answers within ``timeout_s``."""
    from dask.distributed import Client

    if not address.isprintable():
        raise DataError(
            f"{address!r}: not a Dask scheduler address (it holds a newline or another "
            "control character)"
        )
    scheme, sep, rest = address.partition("://")
    host, _, port = rest.rpartition(":")
    if (
        not sep
        or scheme not in SCHEDULER_SCHEMES
        or not host
        or not port.isdigit()
        or not 0 < int(port) < 65536
    ):
        raise DataError(
            f"{address}: not a Dask scheduler address (expected scheme://host:port, "
            f"scheme one of {', '.join(SCHEDULER_SCHEMES)})"
        )
    security = tls.security() if tls is not None else None
    if scheme == "tls" and security is None:
        raise DataError(f"{address}: a TLS scheduler; give the TLS files to reach it")
    if scheme == "ucx" and importlib.util.find_spec("ucp") is None:
        raise DataError(
            f"{address}: a UCX scheduler needs ucx-py, which is not installed "
            "(pip install ucx-py; or reach the scheduler over tcp:// or tls://)"
        )
    if scheme in ("tcp", "tls"):
        probe_scheduler(address, security, timeout_s)
    try:
        return Client(address, timeout=f"{timeout_s}s", security=security)
    except ValueError as err:  # a host Dask cannot parse (an unclosed IPv6 bracket)
        raise DataError(f"{address}: not a Dask scheduler address ({err})") from None
    except (OSError, TimeoutError) as err:
        raise DataError(f"{address}: no Dask scheduler answers ({err})") from None


def probe_scheduler(address: str, security, timeout_s: float) -> None:
    """Ask ``address`` who it is, every step within ``timeout_s``: a server that does not
    speak Dask (an HTTP server, one that accepts and stays silent) is refused in seconds,
    where the client itself would wait on it without end."""
    import asyncio

    from distributed.comm import connect as comm_connect

    stage = ["connect"]

    async def ask():
        kw = security.get_connection_args("client") if security is not None else {}
        comm = await asyncio.wait_for(comm_connect(address, timeout=timeout_s, **kw), timeout_s)
        stage[0] = "answer"
        try:
            await asyncio.wait_for(comm.write({"op": "identity", "reply": True}), timeout_s)
            return await asyncio.wait_for(comm.read(), timeout_s)
        finally:
            comm.abort()

    try:
        answer = asyncio.run(ask())
    except TimeoutError:
        raise DataError(
            f"{address}: no Dask scheduler answers within {timeout_s:g} s (nothing there, "
            "or a server that does not speak Dask)"
        ) from None
    except ValueError as err:
        if stage[0] == "connect":
            raise DataError(f"{address}: not a Dask scheduler address ({err})") from None
        raise DataError(f"{address}: the server there does not speak Dask's protocol") from None
    except Exception as err:  # noqa: BLE001 - whatever a stranger's bytes make the comm raise
        if stage[0] == "answer" or isinstance(err, MemoryError):
            raise DataError(
                f"{address}: the server there does not speak Dask's protocol (its answer "
                f"is no Dask message: {type(err).__name__})"
            ) from None
        raise DataError(
            f"{address}: no Dask scheduler answers ({type(err).__name__}: "
            f"{' '.join(str(err).split())[:200]})"
        ) from None
    if not (isinstance(answer, dict) and answer.get("type") == "Scheduler"):
        raise DataError(f"{address}: the server there is not a Dask scheduler")
