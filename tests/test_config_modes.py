"""File modes are octal wherever a user reads them: `config check`'s effective settings (valid TOML
that reads back to the same mode) and the one-line error for a mode out of range."""

import tomllib

from trackd.cli import main
from trackd.config import Config
from trackd.config.settings import octal_keys


def test_every_file_mode_setting_is_marked_octal():
    assert octal_keys(Config) == {"control.mode"}


def test_config_check_prints_the_mode_in_octal_and_the_output_reads_back(tmp_path, capsys):
    path = tmp_path / "trackd.toml"
    path.write_text("[control]\nmode = 0o640\n")
    assert main(["config", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "\nmode = 0o640\n" in out
    assert tomllib.loads(out)["control"]["mode"] == 0o640


def test_a_mode_out_of_range_is_one_line_in_octal(tmp_path, capsys):
    path = tmp_path / "trackd.toml"
    path.write_text("[control]\nmode = 660\n")  # decimal 660 where 0o660 was meant
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "control.mode: expected a file mode <= 0o777, got 0o1224" in err
