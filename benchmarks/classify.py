"""POST /classify throughput against the same server's trivial endpoint, in one run.

Sets up a temporary SQLite database (migrated) holding a trained model: the five- and
three-level classifiers fitted on 60 synthetic walks (engineer B's walker) labelled by the
quintiles of a latent dominance of their walker parameters, stored and activated as a model
version exactly as ``demeanor train`` stores one. Starts the real server (``demeanor serve
--no-demo`` in a subprocess on 127.0.0.1, one worker, no embedded job worker),
then drives two endpoints with each of two bodies of the same 300-frame gait at 30 fps: JSON
(``application/json``) and binary (``application/x-npy``: the ``.npy`` bytes of the array,
float32 by default, ``--npy-dtype float64`` for the full doubles; ``fps`` in the query):

* ``POST /api/v1/echo-size``: reads the body and answers its length. The floor: everything a
  request costs on this server (HTTP, routing, receiving the body) except the classification.
  The route exists only on a server started with ``DEMEANOR_BENCHMARK_ROUTES=true``, which this
  script sets for its own server; a production server answers 404 there. Each body is measured
  against the floor receiving that same body (the npy body against the floor reading the npy
  bytes, with the same headers and query).
* ``POST /classify``: parse (the JSON scan, or the .npy header and ``frombuffer``), validate,
  29 features, both SVMs, the answer.

Closed loop: ``--clients`` threads, each with its own keep-alive connection, send requests back
to back until ``--requests`` have been answered; the four (body, endpoint) pairs alternate in
``--rounds`` rounds after a warm-up, with the same client code, and the figures are per pair
over all rounds; each round's own ratio (its floor and /classify runs back to back) is reported
too, as a median and a range, which shows how far the machine moved the figure during the run.
The clients share the machine with the server, so their CPU per request is reported too: the
standard library's ``http.client`` (the default) costs about 0.13 ms per request here, httpx
(``--client httpx``, what earlier figures used) about 0.85 ms, more than the floor's server
side, which made that floor a measure of the client. Coordinates are sent
with 5 decimals (10 micrometres), as a motion-capture client would; ``--full-precision`` sends
the 17 significant digits of float64 instead (a 2.5x larger body).

Goal (issue 4): /classify at 70 % or more of the floor's requests per second.

``--compare-with CHECKOUT`` starts a second server from another checkout of this repository
(``git worktree add /tmp/before HEAD~1``, say) on the same database and alternates the two
servers round by round, so that an A/B of two revisions sees the same machine load: on these
shared machines the floor itself moves by a third from one hour to the next.

Run from the repository root: ``.venv/bin/python benchmarks/classify.py``. The last line printed
is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import http.client
import io
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import orjson

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from service.core.classifier import DominanceClassifier, to_level3  # noqa: E402
from service.core.gait.features import (  # noqa: E402
    FEATURE_NAMES,
    FEATURE_VERSION,
    compute_features_many,
)
from service.core.gait.synth import random_walker_params, synthesize_walk  # noqa: E402
from service.db.engine import make_engine, make_sessionmaker, session_scope  # noqa: E402
from service.db.migrate import migrate  # noqa: E402
from service.db.repositories import models as model_rows  # noqa: E402
from service.modeling.serving import dump_artifact  # noqa: E402

LEVELS = np.array(["HS", "S", "N", "D", "HD"])
POSTURE = {"speed": 1.0, "arm_swing_deg": 1.0, "trunk_lean_deg": -1.0, "head_pitch_deg": -1.0}


def store_model(url: str, *, n_gaits: int = 60, seed: int = 0) -> int:
    """Fit and store an active model version; returns its id."""
    rng = np.random.default_rng(seed)
    gaits = [
        synthesize_walk(random_walker_params(rng), n_frames=150, fps=30.0, seed=i)
        for i in range(n_gaits)
    ]
    features = compute_features_many(gaits)
    params = np.array([[g.metadata["walker"][k] for k in POSTURE] for g in gaits])
    z = (params - params.mean(axis=0)) / params.std(axis=0)
    latent = z @ np.array(list(POSTURE.values()))
    ranks = np.argsort(np.argsort(latent))
    y5 = LEVELS[(ranks * 5) // n_gaits]
    r = 2 * (latent - latent.min()) / (latent.max() - latent.min()) - 1
    model5 = DominanceClassifier().fit(features, y5, scores=r)
    model3 = DominanceClassifier().fit(features, to_level3(y5), scores=r)
    artifact, digest = dump_artifact(
        level5=model5, level3=model3, feature_names=list(FEATURE_NAMES)
    )
    engine = make_engine(url)
    try:
        with session_scope(make_sessionmaker(engine)) as session:
            version = model_rows.add_model_version(
                session,
                artifact=artifact,
                artifact_sha256=digest,
                feature_version=FEATURE_VERSION,
                feature_names=list(FEATURE_NAMES),
                training_gait_ids=[f"bench_{i:03d}" for i in range(n_gaits)],
                n_train=n_gaits,
                metrics={"source": "benchmarks/classify.py synthetic walks"},
            )
            model_rows.activate_model_version(session, version.id)
            return version.id
    finally:
        engine.dispose()


def gait_frames(n_frames: int) -> np.ndarray:
    gait = synthesize_walk(
        random_walker_params(np.random.default_rng(7)), n_frames=n_frames, fps=30.0, seed=7
    )
    return np.asarray(gait.frames)


def gait_body(frames: np.ndarray, decimals: int | None) -> bytes:
    joints = frames if decimals is None else np.round(frames, decimals)
    return orjson.dumps({"fps": 30.0, "joints": joints.tolist()})


def npy_body(frames: np.ndarray, dtype: str) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, frames.astype(dtype), allow_pickle=False)
    return buffer.getvalue()


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_server(
    url: str, data_dir: Path, port: int, root: Path = REPO_ROOT
) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "DEMEANOR_DATABASE_URL": url,
        "DEMEANOR_DATA_DIR": str(data_dir),
        "DEMEANOR_EMBEDDED_WORKER": "false",
        "DEMEANOR_MAX_BODY_BYTES": str(8 * 1024 * 1024),
        # The echo-size floor is mounted only on request (off on a production server).
        "DEMEANOR_BENCHMARK_ROUTES": "true",
    }
    # `demeanor serve` itself (one worker): the server a deployment runs, with its HTTP protocol
    # (each response in one write), on a database that already holds the trained model.
    command = [
        sys.executable, "-m", "service", "serve", "--host", "127.0.0.1", "--port", str(port),
        "--no-demo", "--no-access-log",
    ]  # fmt: skip
    # `python -m service` in `root` runs that checkout's code (its folder comes first on the path).
    process = subprocess.Popen(command, cwd=root, env=env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the server exited with status {process.returncode}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return process
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    process.terminate()
    raise RuntimeError("the server did not answer /healthz within 60 s")


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (Linux /proc), or None elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def drive(
    base: str,
    path: str,
    body: bytes,
    *,
    requests: int,
    clients: int,
    client: str = "stdlib",
    content_type: str = "application/json",
) -> dict[str, Any]:
    """Closed loop: ``clients`` threads send until ``requests`` answers; latencies in ms."""
    remaining = [requests]
    lock = threading.Lock()
    latencies: list[float] = []
    errors: list[str] = []
    headers = {"content-type": content_type}

    host, port = base.removeprefix("http://").rsplit(":", 1)

    def httpx_client() -> None:
        with httpx.Client(base_url=base, timeout=60) as http_client:
            while True:
                with lock:
                    if remaining[0] <= 0:
                        return
                    remaining[0] -= 1
                started = time.perf_counter()
                response = http_client.post(path, content=body, headers=headers)
                elapsed = time.perf_counter() - started
                with lock:
                    if response.status_code == 200:
                        latencies.append(elapsed * 1000.0)
                    else:
                        errors.append(f"{response.status_code}: {response.text[:200]}")

    def stdlib_client() -> None:
        # The standard library's keep-alive client: less CPU per request than httpx,
        # which matters when the clients share the two cores with the server.
        connection = http.client.HTTPConnection(host, int(port), timeout=60)
        try:
            while True:
                with lock:
                    if remaining[0] <= 0:
                        return
                    remaining[0] -= 1
                started = time.perf_counter()
                connection.request("POST", path, body=body, headers=headers)
                response = connection.getresponse()
                text = response.read()
                elapsed = time.perf_counter() - started
                with lock:
                    if response.status == 200:
                        latencies.append(elapsed * 1000.0)
                    else:
                        errors.append(f"{response.status}: {text[:200]!r}")
        finally:
            connection.close()

    target = httpx_client if client == "httpx" else stdlib_client
    threads = [threading.Thread(target=target) for _ in range(clients)]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    seconds = time.perf_counter() - started
    if errors:
        raise RuntimeError(f"{path}: {len(errors)} failed requests, first: {errors[0]}")
    return {"seconds": seconds, "latencies": latencies}


def summarise(runs: list[dict[str, Any]]) -> dict[str, float | None]:
    latencies = np.concatenate([run["latencies"] for run in runs])
    seconds = sum(run["seconds"] for run in runs)
    cpu = [run.get("server_cpu_s") for run in runs]
    return {
        "requests": int(latencies.size),
        "requests_per_s": float(latencies.size / seconds),
        "p50_ms": float(np.percentile(latencies, 50)),
        "p99_ms": float(np.percentile(latencies, 99)),
        # Server CPU per request: steadier than wall-clock figures on a shared machine.
        "server_cpu_ms_per_request": None
        if None in cpu
        else 1000.0 * sum(c for c in cpu if c is not None) / latencies.size,
        # This process's CPU (all client threads) per request: the clients share the two
        # cores with the server, so a client costing as much as the floor would cap both.
        "client_cpu_ms_per_request": 1000.0
        * sum(run["client_cpu_s"] for run in runs)
        / latencies.size,
    }


def measured(pid: int, base: str, path: str, body: bytes, **kwargs: Any) -> dict[str, Any]:
    before = process_cpu_s(pid)
    client_before = time.process_time()
    run = drive(base, path, body, **kwargs)
    run["client_cpu_s"] = time.process_time() - client_before
    after = process_cpu_s(pid)
    run["server_cpu_s"] = None if before is None or after is None else after - before
    return run


FLOOR = "/api/v1/echo-size"
NPY_TYPE = "application/x-npy"


def pair_figures(floor_runs: list[dict[str, Any]], classify_runs: list[dict[str, Any]]) -> Any:
    """The summaries of one body's floor and /classify runs, and their ratios."""
    floor = summarise(floor_runs)
    classify = summarise(classify_runs)
    ratio = float(classify["requests_per_s"] or 0) / float(floor["requests_per_s"] or 1)
    cpu_floor = floor["server_cpu_ms_per_request"]
    cpu_classify = classify["server_cpu_ms_per_request"]
    cpu_ratio = cpu_floor / cpu_classify if cpu_floor and cpu_classify else None
    # Each round's own ratio (its floor and /classify run back to back): how much the machine
    # moved the figure while this ran.
    per_round = [
        (len(c["latencies"]) / c["seconds"]) / (len(f["latencies"]) / f["seconds"])
        for f, c in zip(floor_runs, classify_runs, strict=True)
    ]
    return {
        "classify": classify,
        "floor_echo_size": floor,
        "ratio_of_floor": ratio,
        "ratio_per_round": {
            "median": float(np.median(per_round)),
            "min": float(min(per_round)),
            "max": float(max(per_round)),
            "rounds": len(per_round),
        },
        "server_cpu_ratio_of_floor": cpu_ratio,
        # The classification's own server CPU: what /classify costs beyond reading the body.
        "added_server_cpu_ms": None
        if cpu_floor is None or cpu_classify is None
        else cpu_classify - cpu_floor,
        "meets_goal": ratio >= 0.70,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--requests", type=int, default=1000, help="per endpoint per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--clients", type=int, default=4, help="concurrent closed-loop clients")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=40)
    parser.add_argument(
        "--client",
        choices=("stdlib", "httpx"),
        default="stdlib",
        help="HTTP client of the load threads (same for every endpoint)",
    )
    parser.add_argument(
        "--full-precision",
        action="store_true",
        help="send float64 coordinates at 17 significant digits in the JSON body",
    )
    parser.add_argument(
        "--npy-dtype",
        choices=("float32", "float64"),
        default="float32",
        help="dtype of the .npy body's array",
    )
    parser.add_argument(
        "--compare-with",
        type=Path,
        metavar="CHECKOUT",
        help="also start the server of another checkout of this repository (e.g. a `git "
        "worktree add` of an earlier commit) on the same database, and alternate the two "
        "servers round by round: an A/B of two revisions under the same machine load",
    )
    args = parser.parse_args()
    roots = {"this checkout": REPO_ROOT}
    if args.compare_with is not None:
        compared = args.compare_with.resolve()
        if not (compared / "service" / "__main__.py").is_file():
            parser.error(f"--compare-with {compared}: not a checkout of this repository")
        roots["compared"] = compared

    frames = gait_frames(args.frames)
    bodies = {
        "json": (gait_body(frames, None if args.full_precision else 5), "application/json", ""),
        "npy": (npy_body(np.round(frames, 5), args.npy_dtype), NPY_TYPE, "?fps=30"),
    }
    runs: dict[tuple[str, str, str], list[dict[str, Any]]] = {
        (label, name, path): []
        for label in roots
        for name in bodies
        for path in (FLOOR, "/classify")
    }
    with tempfile.TemporaryDirectory(prefix="demeanor-bench-classify-") as folder:
        data_dir = Path(folder)
        url = f"sqlite:///{data_dir / 'bench.db'}"
        migrate(url)
        version_id = store_model(url)
        servers: dict[str, tuple[subprocess.Popen[bytes], str]] = {}
        try:
            for label, root in roots.items():
                port = free_port()
                servers[label] = (
                    start_server(url, data_dir, port, root),
                    f"http://127.0.0.1:{port}",
                )
                check_answers(servers[label][1], bodies, version_id)
            for round_index in range(args.rounds + 1):
                warm = round_index == 0  # the first pass is the warm-up, not measured
                for (label, name, path), pair_runs in runs.items():
                    server, base = servers[label]
                    body, content_type, query = bodies[name]
                    kwargs: dict[str, Any] = {
                        "clients": args.clients,
                        "client": args.client,
                        "content_type": content_type,
                    }
                    if warm:
                        drive(base, path + query, body, requests=args.warmup, **kwargs)
                    else:
                        pair_runs.append(
                            measured(
                                server.pid,
                                base,
                                path + query,
                                body,
                                requests=args.requests,
                                **kwargs,
                            )
                        )
        finally:
            for server, _ in servers.values():
                server.terminate()
                server.wait(timeout=30)

    by_server = {
        label: {
            name: pair_figures(runs[(label, name, FLOOR)], runs[(label, name, "/classify")])
            for name in bodies
        }
        for label in roots
    }
    pairs = by_server["this checkout"]
    figures = {
        "benchmark": "classify",
        "frames": args.frames,
        "body_bytes": {name: len(body) for name, (body, _, _) in bodies.items()},
        "full_precision": args.full_precision,
        "npy_dtype": args.npy_dtype,
        "clients": args.clients,
        "client": args.client,
        "rounds": args.rounds,
        "requests_per_round": args.requests,
        "bodies": pairs,
        "compared": None
        if args.compare_with is None
        else {"checkout": str(roots["compared"]), "bodies": by_server["compared"]},
        "goal_ratio": 0.70,
        "meets_goal": {name: pair["meets_goal"] for name, pair in pairs.items()},
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_avg_1m": os.getloadavg()[0],
        },
    }
    print(
        f"{args.frames} frames; {args.clients} {args.client} clients, {args.rounds} rounds x "
        f"{args.requests} requests per endpoint and body; load average {os.getloadavg()[0]:.2f}"
    )
    for label, server_pairs in by_server.items():
        if len(by_server) > 1:
            print(f"== {label}: {roots[label]}")
        print_pairs(server_pairs, bodies)
    print(json.dumps(figures))
    return 0


def check_answers(base: str, bodies: dict[str, tuple[bytes, str, str]], version_id: int) -> None:
    """Both bodies answer 200, with the stored model and the same level."""
    answers = []
    for body, content_type, query in bodies.values():
        check = httpx.post(
            f"{base}/classify{query}",
            content=body,
            headers={"content-type": content_type},
            timeout=60,
        )
        check.raise_for_status()
        if check.json()["model"]["id"] != version_id:
            raise RuntimeError(f"the server answered with model {check.json()['model']}")
        answers.append(check.json()["level"])
    if len(set(answers)) != 1:
        raise RuntimeError(f"the JSON and npy bodies got different levels: {answers}")


def print_pairs(pairs: dict[str, Any], bodies: dict[str, tuple[bytes, str, str]]) -> None:
    for name, pair in pairs.items():
        body, content_type, _ = bodies[name]
        print(f"{name} body ({content_type}, {len(body):,} bytes):")
        for label, figure in (
            ("echo-size (floor)", pair["floor_echo_size"]),
            ("/classify", pair["classify"]),
        ):
            cpu = figure["server_cpu_ms_per_request"]
            print(
                f"  {label:>18}: {figure['requests_per_s']:8.1f} req/s   "
                f"p50 {figure['p50_ms']:6.2f} ms   p99 {figure['p99_ms']:6.2f} ms   server CPU "
                + ("n/a" if cpu is None else f"{cpu:.3f} ms/request")
                + f"   client CPU {figure['client_cpu_ms_per_request']:.2f} ms/request"
            )
        cpu_ratio = pair["server_cpu_ratio_of_floor"]
        print(
            f"  /classify at {100 * pair['ratio_of_floor']:.1f} % of the floor's requests/s "
            "(goal: 70 %)"
            + ("" if cpu_ratio is None else f"; by server CPU per request: {100 * cpu_ratio:.1f} %")
            + ("; goal met" if pair["meets_goal"] else "; goal NOT met")
        )
        rounds = pair["ratio_per_round"]
        print(
            f"  per round: median {100 * rounds['median']:.1f} %, "
            f"{100 * rounds['min']:.1f}-{100 * rounds['max']:.1f} % over {rounds['rounds']} rounds"
        )


if __name__ == "__main__":
    sys.exit(main())
