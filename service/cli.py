"""The `semslam` command line: one thin entry point, one module per subcommand.

Each subcommand lives in ``service/cmd_<name>.py`` and exposes

    HELP: str                                   # one line for ``semslam --help``
    def add_arguments(parser) -> None           # declare its flags
    def run(args) -> int                        # do the work, return the exit code

Command modules import their heavy dependencies (Zenoh, OpenCV, SQLAlchemy) inside ``run`` so that
``semslam --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

#: Subcommands in the order ``semslam --help`` lists them.
COMMANDS = ("serve", "replay", "run_sequence", "localize", "evaluate", "simulate", "export", "migrate", "demo")

#: Our own loggers: INFO by default, DEBUG with -v. Every other library (faiss' loader, uvicorn, httpx...) logs
#: warnings only, unless -vv.
OWN_LOGGERS = ("semslam_core", "storage", "api", "service", "simulator", "semslam")


def version() -> str:
    """``semslam X.Y.Z (Python ..., eclipse-zenoh ...)`` from the installed distribution's metadata."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    def v(name: str) -> str:
        try:
            return dist_version(name)
        except PackageNotFoundError:
            return "not installed"

    return f"semslam {v('semslam')} (Python {sys.version.split()[0]}, eclipse-zenoh {v('eclipse-zenoh')})"


def configure_logging(verbose: int) -> None:
    """Default: our INFO and everyone's warnings; -v: our DEBUG; -vv: everything at DEBUG."""
    fmt = "%(asctime)s %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=logging.DEBUG if verbose >= 2 else logging.WARNING, format=fmt)
    for name in OWN_LOGGERS:
        logging.getLogger(name).setLevel(logging.DEBUG if verbose >= 1 else logging.INFO)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="semslam", description="Topological semantic mapping for mobile robots.")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output: -v semslam's debug lines, -vv every library's too")
    parser.add_argument("--version", action="version", version=version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"service.cmd_{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"service.cmd_{name}":
                continue  # subcommand not built yet
            raise
        # argparse %-formats help strings (not descriptions): a literal "100%" must not crash --help
        cmd = sub.add_parser(name.replace("_", "-"), help=module.HELP.replace("%", "%%"), description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(func=module.run)
    return parser


#: environment variable: threads per native thread pool (OpenBLAS / MKL / OpenMP, i.e. numpy's BLAS and faiss)
BLAS_THREADS_ENV = "SEMSLAM_BLAS_THREADS"


def limit_native_threads() -> int:
    """One thread per native pool unless ``SEMSLAM_BLAS_THREADS`` says otherwise. semslam parallelises by robot
    (daemon workers), and its matrix products are small: measured on the 2-core machine, OpenBLAS' own thread
    pool under load made a (2600 x 288) matrix-vector product 66 ms instead of 0.1 ms, and a daemon with one robot
    sustained 5.4 frames/s instead of 26.6 (benchmarks/bench_ingest.py). Set before the libraries start their
    pools (environment) and for those already loaded (threadpoolctl). Returns the limit."""
    import os

    raw = os.environ.get(BLAS_THREADS_ENV, "1")
    try:
        n = max(1, int(raw))
    except ValueError:
        n = 1
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, str(n))
    import numpy  # noqa: F401 - loads the BLAS library so that threadpoolctl finds it
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=n)
    return n


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    limit_native_threads()
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
