"""`d2c serve`'s flags: refused values name the flag, the value and the rule (exit 1, nothing started)."""

from __future__ import annotations

import pytest

from cli.main import main


@pytest.mark.parametrize("argv, message", [
    (["--port", "99999"], "d2c serve: --port: Input should be less than or equal to 65535 (got 99999)"),
    (["--workers", "-1"], "d2c serve: --workers: Input should be greater than or equal to 0 (got -1)"),
    (["--db", "mysql://x@y/z"], "d2c serve: --db: database URL scheme 'mysql' is not supported; use "
                                "sqlite:///PATH or postgresql+psycopg://USER@HOST:PORT/DB"),
])
def test_serve_refuses_bad_flags_naming_them(argv, message, capsys, tmp_path):
    assert main(["serve", "--data-dir", str(tmp_path / "data"), *argv]) == 1
    assert capsys.readouterr().err.strip().endswith(message)


def test_serve_reads_its_settings_from_d2c_variables(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("D2C_MAX_ACTIVE_RUNS", "0")
    assert main(["serve", "--data-dir", str(tmp_path / "data")]) == 1
    assert "D2C_MAX_ACTIVE_RUNS: Input should be greater than or equal to 1 (got '0')" in capsys.readouterr().err


def test_serve_db_given_a_run_folders_file_serves_that_folder(tmp_path, capsys):
    """`d2c serve --db OUT/d2c.sqlite` (a path, no URL): the database is that file and its folder is the data
    folder, where the run's artifacts are; --data-dir still wins; a missing file is refused by name."""
    import argparse

    from cli.serve import _database_file

    out = tmp_path / "demo-out"
    out.mkdir()
    (out / "d2c.sqlite").write_bytes(b"")
    args = argparse.Namespace(db=str(out / "d2c.sqlite"), data_dir=None)
    assert _database_file(args) == {"database_url": f"sqlite:///{(out / 'd2c.sqlite').resolve()}",
                                    "data_dir": out.resolve()}
    args.data_dir = str(tmp_path / "elsewhere")
    assert _database_file(args) == {"database_url": f"sqlite:///{(out / 'd2c.sqlite').resolve()}"}
    assert _database_file(argparse.Namespace(db="sqlite:///x.sqlite", data_dir=None)) == {}
    assert main(["serve", "--db", str(tmp_path / "nope.sqlite")]) == 1
    assert f"--db '{tmp_path / 'nope.sqlite'}': no such file" in capsys.readouterr().err
