"""The study's output directory: rows as Parquet, written as they finish, resumable (ROS-free).

Layout of ``DIR``::

    study.json                       # the validated study, its fingerprint, the task count
    study.yaml                       # a copy of the study file as given
    results.parquet                  # all rows, written when a run completes (compaction)
    parts/part-<run>-<seq>.parquet   # rows of a run in progress, one file per finished batch

Every file is written to ``NAME.tmp`` and renamed, so a killed process leaves either the whole
file or none (``*.tmp`` files are ignored).  A batch is written as soon as Ray returns it, so a
killed driver loses only the rows it had not yet received.  Reading concatenates
``results.parquet`` and the parts and keeps the first row of each ``task_id``: a crash between
writing ``results.parquet`` and removing the parts it absorbed cannot produce a duplicate.
"""

from __future__ import annotations

import glob
import json
import os
import uuid
from typing import Iterable, Optional

import pyarrow as pa
import pyarrow.parquet as pq

from bioplan_executor.study.task import ROW_FIELDS

__all__ = ['SCHEMA', 'ResultStore']

_F, _I, _S, _B = pa.float64(), pa.int64(), pa.string(), pa.bool_()
_TYPES = {
    'task_id': _I, 'key': _S, 'sex': _S, 'body_mass_kg': _F, 'height_m': _F,
    'mass_percentile': _F, 'height_percentile': _F, 'side': _S, 'scenario': _S,
    'force_model': _S, 'limits': _S, 'shoulder_force_max': _F, 'elbow_force_max': _F,
    'elbow_torque_max': _F, 'seed': _I, 'planner': _S, 'upper_mass_kg': _F, 'fore_mass_kg': _F,
    'upper_length_m': _F, 'fore_length_m': _F, 'success': _B, 'limb_success': _B,
    'error_code': _S, 'message': _S, 'tightest': _S, 'min_force_margin': _F,
    'min_clearance_m': _F, 'recheck_valid': _B, 'mp_pos_len_m': _F, 'mp_ori_len_rad': _F,
    'to_pos_len_m': _F, 'to_ori_len_rad': _F, 'mp_cost': _F, 'to_cost': _F, 'lower_bound': _F,
    'to_status': _S, 'mp_time_s': _F, 'to_time_s': _F, 'plan_time_s': _F, 'robot_enabled': _B,
    'robot_success': _B, 'robot_error_code': _S, 'robot_time_s': _F, 'robot_samples': _I,
    'robot_ik_error_m': _F, 'task_time_s': _F, 'host': _S, 'worker_pid': _I, 'finished_at': _F,
}
#: One row per task (see :data:`task.ROW_FIELDS`); nullable where a failed plan has no value.
SCHEMA = pa.schema([pa.field(k, _TYPES[k]) for k in ROW_FIELDS])


def _atomic_write_table(table: pa.Table, path: str) -> None:
    tmp = path + '.tmp'
    pq.write_table(table, tmp)
    with open(tmp, 'rb') as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _atomic_write_text(text: str, path: str) -> None:
    tmp = path + '.tmp'
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class ResultStore:
    """Rows of one study directory (see the module docstring)."""

    def __init__(self, directory: str):
        self.dir = os.path.abspath(directory)
        self.parts_dir = os.path.join(self.dir, 'parts')
        self.results_path = os.path.join(self.dir, 'results.parquet')
        self.meta_path = os.path.join(self.dir, 'study.json')
        self._run = uuid.uuid4().hex[:8]
        self._seq = 0

    # ------------------------------------------------------------------ metadata
    def exists(self) -> bool:
        return os.path.exists(self.meta_path)

    def meta(self) -> dict:
        with open(self.meta_path, 'r', encoding='utf-8') as fh:
            return json.load(fh)

    def create(self, meta: dict, study_text: Optional[str]) -> None:
        os.makedirs(self.parts_dir, exist_ok=True)
        if study_text is not None:
            _atomic_write_text(study_text, os.path.join(self.dir, 'study.yaml'))
        _atomic_write_text(json.dumps(meta, indent=1, sort_keys=True), self.meta_path)

    # ------------------------------------------------------------------ rows
    def part_files(self) -> list:
        return sorted(glob.glob(os.path.join(self.parts_dir, 'part-*.parquet')))

    def append(self, rows: Iterable[dict]) -> Optional[str]:
        """Write finished rows as one new part file (atomic); return its path."""
        rows = list(rows)
        if not rows:
            return None
        os.makedirs(self.parts_dir, exist_ok=True)
        self._seq += 1
        path = os.path.join(self.parts_dir, f'part-{self._run}-{self._seq:06d}.parquet')
        _atomic_write_table(pa.Table.from_pylist(rows, schema=SCHEMA), path)
        return path

    def read(self) -> pa.Table:
        """Every row, one per task_id (first occurrence), sorted by task_id."""
        tables = []
        if os.path.exists(self.results_path):
            tables.append(pq.read_table(self.results_path, schema=SCHEMA))
        tables += [pq.read_table(p, schema=SCHEMA) for p in self.part_files()]
        if not tables:
            return SCHEMA.empty_table()
        t = pa.concat_tables(tables)
        ids = t.column('task_id').to_pylist()
        seen, keep = set(), []
        for i, tid in enumerate(ids):
            if tid not in seen:
                seen.add(tid)
                keep.append(i)
        t = t.take(pa.array(keep, pa.int64())) if len(keep) != len(ids) else t
        return t.sort_by('task_id')

    def done_ids(self) -> set:
        return set(self.read().column('task_id').to_pylist())

    def compact(self) -> pa.Table:
        """Merge results.parquet and the parts into results.parquet; remove the parts."""
        parts = self.part_files()
        table = self.read()
        if parts or not os.path.exists(self.results_path):
            _atomic_write_table(table, self.results_path)
            for p in parts:
                os.remove(p)
        return table
