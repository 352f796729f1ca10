"""``endonav.outputs``: where a command will write is checked for real, with one-line errors."""

import os

import pytest

from endonav.errors import EndoNavError
from endonav.outputs import check_output_dir, check_output_file


def test_output_file_accepts_new_folders_and_leaves_nothing_behind(tmp_path):
    assert check_output_file(tmp_path / "a" / "b" / "v.png", "--out", (".png",)) == tmp_path / "a" / "b" / "v.png"
    assert check_output_file(str(tmp_path / "V.PNG"), "--out", (".png",)).name == "V.PNG"  # any case
    assert check_output_dir(tmp_path / "run" / "1", "--out") == tmp_path / "run" / "1"
    assert list(tmp_path.iterdir()) == []  # the write probe is removed and no folder is made


@pytest.mark.parametrize("check, msg", [
    (lambda p: check_output_file(p / "afile" / "x" / "v.png", "--out"), "afile is a file, not a folder"),
    (lambda p: check_output_file(p / "dir", "--depth"), "--depth {p}/dir is a folder"),
    (lambda p: check_output_file(p / "v.jpg", "--out", (".png",)), "must end in .png"),
    (lambda p: check_output_dir(p / "afile", "--out"), "--out {p}/afile is a file; expected a folder"),
    (lambda p: check_output_dir(p / "afile" / "run", "--out"), "afile is a file, not a folder"),
])
def test_unusable_outputs_are_one_line_errors(tmp_path, check, msg):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "dir").mkdir()
    with pytest.raises(EndoNavError) as exc:
        check(tmp_path)
    assert msg.format(p=tmp_path) in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes through chmod")
def test_read_only_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(EndoNavError, match="cannot write in"):
            check_output_file(ro / "v.png", "--out")
        with pytest.raises(EndoNavError, match="cannot write in"):
            check_output_dir(ro / "run", "--out")
    finally:
        ro.chmod(0o755)
