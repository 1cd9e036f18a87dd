"""onboard.config.load_toml: the cached parse never leaks between callers or outlives an edit."""

from __future__ import annotations

import pytest

from onboard.config import ConfigError, load_toml


def test_each_load_is_a_fresh_copy_of_the_files_tables(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text('[mass]\nvalue = 0.5\nlist = [1, 2]\n')
    first = load_toml(p)
    first["mass"]["value"] = -1.0
    first["mass"]["list"].append(3)
    del first["mass"]
    again = load_toml(p)
    assert again == {"mass": {"value": 0.5, "list": [1, 2]}}
    assert again is not load_toml(p)


def test_an_edited_file_is_parsed_again(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text("x = 1\n")
    assert load_toml(p) == {"x": 1}
    p.write_text("x = 2\n")              # the same size and, on a coarse clock, the same mtime
    assert load_toml(p) == {"x": 2}
    p.write_text("x = \n")
    with pytest.raises(ConfigError) as e:
        load_toml(p)
    assert "not valid TOML" in e.value.reason and e.value.file == str(p)
    p.write_text("x = 1\n")              # back to bytes parsed before: the same tables
    assert load_toml(p) == {"x": 1}
