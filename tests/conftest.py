"""Fixtures of the end-to-end tests: the whole graph started by the launcher, an operator client."""

from __future__ import annotations

import os

import pytest


@pytest.fixture
def graph(tmp_path, monkeypatch, starts_graph):
    """The five-node graph, started like `launch_graph` does, bags and logs under tmp_path."""
    from bioplan_executor.launcher import Graph
    monkeypatch.setenv('BIOPLAN_ROOT', str(tmp_path))
    running = Graph(log_dir=tmp_path / 'logs')
    running.start()
    try:
        missing = running.wait_ready(timeout=120.0, progress=lambda *_: None)
        assert not missing, f'graph not ready: {missing}\n' + '\n'.join(
            f'{d.name}: {d.description}\n{d.log_tail}' for d in running.dead_nodes())
        yield running
    finally:
        running.stop()
        for name, process in running.processes.items():
            text = process.log_text()
            print(f'----- {name} (exit {process.returncode()}) -----\n{text[-3000:]}')


@pytest.fixture
def graph_with(tmp_path, monkeypatch, starts_graph):
    """Factory: the five-node graph with ``{node: {param: value}}`` merged into graph.yaml."""
    from bioplan_executor.launcher import Graph, write_params
    monkeypatch.setenv('BIOPLAN_ROOT', str(tmp_path))
    started = []

    def start(overrides: dict) -> Graph:
        graph = Graph(params_file=write_params(tmp_path / 'graph.yaml', overrides),
                      log_dir=tmp_path / 'logs')
        started.append(graph)
        graph.start()
        missing = graph.wait_ready(timeout=120.0, progress=lambda *_: None)
        assert not missing, f'graph not ready: {missing}'
        return graph

    yield start
    for graph in started:
        graph.stop()
        for name, process in graph.processes.items():
            print(f'----- {name} (exit {process.returncode()}) -----\n{process.log_text()[-3000:]}')


@pytest.fixture
def operator(starts_nodes):
    from bioplan_executor.operator.client import OperatorClient
    client = OperatorClient(f'test_operator_{os.getpid()}')
    yield client
    client.close()

