"""The Ray executor (optional extra caal[ray]): a local Ray of 2 CPUs writes the same labels as the local executor."""

import pytest

from caal.cli import main
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

ray = pytest.importorskip("ray", reason="the ray extra is not installed")


def files(folder):
    skip = {".caal_manifest.jsonl", "report.md"}  # the manifest's line order and the report's timing differ by run
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file() and p.name not in skip}


def test_ray_labels_byte_for_byte_as_local(tmp_path):
    data = tmp_path / "data"
    simulate_labeling_dataset(data, seed=3, spec=LabelingSceneSpec(num_frames=40), progress=False)
    try:
        for method in ("robust", "paper"):  # one local Ray for both (the second run finds it started)
            local, remote = tmp_path / f"local_{method}", tmp_path / f"ray_{method}"
            assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(local), "--method", method, "--workers", "1", "--quiet"]) == 0
            assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(remote), "--method", method, "--workers", "2",
                         "--executor", "ray", "--quiet"]) == 0
            written = files(local)
            assert len([n for n in written if n.endswith(".label")]) == 40
            assert files(remote) == written
    finally:
        ray.shutdown()


def test_an_unreachable_cluster_is_one_line(tmp_path, capsys):
    data = tmp_path / "data"
    simulate_labeling_dataset(data, seed=3, spec=LabelingSceneSpec(num_frames=2), progress=False)
    code = main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "o"), "--executor", "ray",
                 "--ray-address", "127.0.0.1:1", "--quiet"])
    assert code == 2
    assert "cannot reach Ray at 127.0.0.1:1" in capsys.readouterr().err
    for address, message in (("bogus", "expected auto, HOST:PORT"), (None, "")):
        flags = ["--executor", "ray", "--ray-address", address] if address else ["--ray-address", "auto"]
        assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "o"), *flags, "--quiet"]) == 2
        assert (message or "--ray-address is for --executor ray") in capsys.readouterr().err
