"""``metrics.json``: merging keeps other stages' keys, numpy values, torn and foreign files refused untouched."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.io.metrics import METRICS_FILE, merge_metrics, read_metrics, update_metrics


def test_update_merge_read(tmp_path: Path):
    with pytest.raises(InputError, match="metrics.json: not found"):
        read_metrics(tmp_path)
    path = update_metrics(tmp_path, {"frames": [1, 2], "summary": {"psnr": np.float32(30.5)}})
    assert path == tmp_path / METRICS_FILE
    assert merge_metrics(tmp_path, "eval", {"ate": np.array([1.0, 2.0])}) == path
    data = read_metrics(tmp_path)
    assert data == {"frames": [1, 2], "summary": {"psnr": 30.5}, "eval": {"ate": [1.0, 2.0]}}
    assert path.read_text() == json.dumps(data, indent=1) + "\n"
    update_metrics(tmp_path, {"summary": {"frames": 2}})  # a key is replaced, the others kept
    assert read_metrics(tmp_path) == {"frames": [1, 2], "summary": {"frames": 2}, "eval": {"ate": [1.0, 2.0]}}


def test_bad_files_are_left_untouched(tmp_path: Path):
    path = tmp_path / METRICS_FILE
    path.write_text("{torn")
    with pytest.raises(InputError, match="metrics.json: not valid JSON"):
        update_metrics(tmp_path, {"a": 1})
    with pytest.raises(InputError, match="not valid JSON"):
        read_metrics(tmp_path)
    assert path.read_text() == "{torn"
    path.write_text("[1]")
    with pytest.raises(InputError, match="metrics.json: expected a JSON object"):
        merge_metrics(tmp_path, "a", 1)
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        update_metrics(tmp_path / "fresh", {"a": object()})
