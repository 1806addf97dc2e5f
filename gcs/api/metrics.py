"""Prometheus metrics of one service instance: jobs by state, stage durations, upload results."""

from __future__ import annotations

from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

from gcs.store import Store

_STAGE_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800)
_HTTP_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5)


class _JobsByState(Collector):
    """Read at scrape time from the database, so the gauge survives restarts and sees every worker."""

    def __init__(self, store: Store) -> None:
        self.store = store

    def collect(self) -> Iterator[GaugeMetricFamily]:
        g = GaugeMetricFamily("gcs_jobs", "Planning jobs by state.", labels=["state"])
        for state, n in self.store.jobs_by_state().items():
            g.add_metric([state], n)
        yield g


class ServiceMetrics:
    """A registry of its own per app instance (several apps in one test process never collide)."""

    def __init__(self, store: Store) -> None:
        self.registry = CollectorRegistry()
        self.registry.register(_JobsByState(store))
        self.stage_seconds = Histogram(
            "gcs_plan_stage_duration_seconds", "Wall time of each planning stage.", ["stage"],
            buckets=_STAGE_BUCKETS, registry=self.registry,
        )
        self.jobs_finished = Counter(
            "gcs_jobs_finished_total", "Planning jobs that ended, by final state.", ["state"], registry=self.registry
        )
        self.upload_results = Counter(
            "gcs_vehicle_uploads_total", "Vehicle uploads by result (verified, failed, ...).", ["result"],
            registry=self.registry,
        )
        self.client_disconnects = Counter(
            "gcs_http_client_disconnects_total",
            "Requests whose client went away before the answer (status label 499; not server errors).",
            ["method", "route"], registry=self.registry,
        )
        self.http_seconds = Histogram(
            "gcs_http_request_duration_seconds", "Request handling time by route.", ["method", "route", "status"],
            buckets=_HTTP_BUCKETS, registry=self.registry,
        )

    # the jobs.Observer protocol
    def stage_finished(self, stage: str, seconds: float) -> None:
        self.stage_seconds.labels(stage).observe(seconds)

    def job_finished(self, state: str) -> None:
        self.jobs_finished.labels(state).inc()

    def upload_finished(self, result: str) -> None:
        self.upload_results.labels(result).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)
