"""A re-run of the import into a crafted dataset removes nothing outside it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from demokit.datasets.agc import ImportConfig, import_agc
from demokit.errors import DatasetError
from tests.datasets.agc.conftest import Tree

pytest.importorskip("ale_py")


@pytest.mark.parametrize("how", ["dotdot", "absolute", "link"])
def test_rerun_into_a_crafted_dataset_removes_nothing_outside(
    agc_tree: Tree, tmp_path: Path, how: str
) -> None:
    out = tmp_path / "pinball"
    victim = tmp_path / "victim.txt"
    victim.write_text("not demokit's\n")
    import_agc(ImportConfig(root=agc_tree.v2, out=out, workers=1, batch_size=8))
    index = out / "index.jsonl"
    rows = [json.loads(line) for line in index.read_text().splitlines()]
    row = rows[0]
    (out / "episodes" / row["location"]).unlink()
    row["location"] = {"dotdot": "../../victim.txt", "absolute": str(victim)}.get(how, "x.mcap")
    if how == "link":
        (out / "episodes" / "x.mcap").symlink_to(victim)
    del row["metadata"]["extra"]["screens_sha256"]  # the re-run would replace this copy
    index.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(DatasetError, match="inside the dataset") as err:
        import_agc(ImportConfig(root=agc_tree.v2, out=out, workers=1, batch_size=8))
    assert len(str(err.value).splitlines()) == 1
    assert victim.read_text() == "not demokit's\n" and not victim.is_symlink()
