"""jaxwork.io: the table writer and the grasp reader agree, and files are written whole or not at all."""

import json

import numpy as np
import pytest

from jaxwork.errors import JaxworkError
from jaxwork.io import GRASP_COLUMNS, atomic_open, read_grasps, write_table


def _columns(n=3):
    rng = np.random.default_rng(0)
    quaternions = rng.normal(size=(n, 4))
    quaternions /= np.linalg.norm(quaternions, axis=1, keepdims=True)
    columns = {"grasp": np.arange(n), "q_w": rng.random(n)}
    for i, name in enumerate(GRASP_COLUMNS[:4]):
        columns[name] = quaternions[:, i]
    for name in GRASP_COLUMNS[4:7]:
        columns[name] = rng.normal(size=n) * 0.01
    columns["width"] = np.full(n, 0.05)
    return columns


@pytest.mark.parametrize("suffix", [".json", ".csv"])
def test_a_written_table_reads_back_as_its_grasps(tmp_path, suffix):
    columns = _columns()
    path = write_table(tmp_path / f"t{suffix}", columns, meta={"task": "lift"})
    grasps = read_grasps(str(path))
    params = np.stack([columns[c] for c in GRASP_COLUMNS[:7]], axis=1)
    np.testing.assert_allclose(np.asarray(grasps.T_object_gripper.wxyz_xyz), params, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(grasps.width), columns["width"], rtol=1e-6)
    if suffix == ".json":
        data = json.loads(path.read_text())
        assert data["meta"] == {"task": "lift"} and len(data["grasps"]) == 3
        assert isinstance(data["grasps"][0]["grasp"], int)


def test_npz_holds_the_columns_and_the_extra_arrays(tmp_path):
    columns = _columns()
    path = write_table(tmp_path / "t.npz", columns, extra={"forces": np.zeros((3, 2, 5))})
    with np.load(path) as data:
        assert set(data) == {*columns, "forces"} and data["forces"].shape == (3, 2, 5)


def test_bad_suffix_and_failed_writes_leave_nothing(tmp_path):
    with pytest.raises(JaxworkError, match="must end in"):
        write_table(tmp_path / "t.txt", _columns())
    target = tmp_path / "t.json"
    with pytest.raises(RuntimeError), atomic_open(target) as f:
        f.write("half")
        raise RuntimeError
    assert list(tmp_path.iterdir()) == []
