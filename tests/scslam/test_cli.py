import subprocess
import sys

import yaml

from scslam.cli import main


def test_config_show_layers(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("data:\n  width: 832\n")
    assert main(["config", "show", "--config", str(f), "--set", "data.height=256"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["data"]["width"] == 832 and shown["data"]["height"] == 256


def test_user_error_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("data:\n  widht: 832\n")
    assert main(["config", "show", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "c.yaml: data.widht: unknown key" in err[0]
    assert "Traceback" not in err[0]


def test_console_script_entry_point():
    out = subprocess.run([sys.executable, "-m", "scslam.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "eval-odom" in out.stdout
