"""The `--cluster` option of `twin campaign` and `twin evaluate`.

add_cluster_arg(parser)            # adds --cluster local | local:N | tcp://HOST:PORT
with cluster_from_args(args) as c:  # None without --cluster, else an open twin.cluster
    run_campaign(..., cluster=c)
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator

from twin.cluster import Cluster, ClusterError, ClusterSpec, open_cluster, parse_cluster


def _cluster_type(text: str) -> ClusterSpec:
    try:
        return parse_cluster(text)
    except ClusterError as e:  # argparse prints it with the usage line and exits 2
        raise argparse.ArgumentTypeError(str(e)) from e


def add_cluster_arg(parser: argparse.ArgumentParser) -> None:
    """Add `--cluster SPEC` (default: none, the command runs as before)."""
    parser.add_argument(
        "--cluster",
        metavar="SPEC",
        type=_cluster_type,
        help="run the tasks on Dask: local (one worker process per CPU), local:N, or "
        "tcp://HOST:PORT of a running `dask scheduler`; a local cluster listens on "
        "127.0.0.1 only (docs/campaign.md)",
    )


@contextlib.contextmanager
def cluster_from_args(args: argparse.Namespace) -> Iterator[Cluster | None]:
    """The cluster `--cluster` names, open for the command's duration (None without it)."""
    spec = getattr(args, "cluster", None)
    if spec is None:
        yield None
        return
    with open_cluster(spec) as cluster:
        yield cluster
