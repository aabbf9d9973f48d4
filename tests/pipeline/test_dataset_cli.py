from softtwin.cli.main import main
from softtwin.model.dataset import load_dataset


def test_dataset_command_writes_a_loadable_dataset(tmp_path, capsys):
    out = tmp_path / "cal.npz"
    assert main(["dataset", "-o", str(out), "-n", "40", "--seed", "3"]) == 0
    ds = load_dataset(out)
    assert len(ds) == 40 and ds.inputs.shape[1] == 16 and ds.targets.shape[1] == 12
    assert ds.pose_targets is not None and ds.contact is not None
    assert "40 configurations" in capsys.readouterr().out


def test_dataset_command_refuses_bad_arguments(tmp_path, capsys):
    assert main(["dataset", "-o", str(tmp_path / "x.txt")]) == 2
    assert main(["dataset", "-o", str(tmp_path / "x.npz"), "-n", "0"]) == 2
    assert main(["dataset", "-o", str(tmp_path / "x.npz"), "--profile", "nope"]) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())
