import os
import stat

import pytest

from scrpriors.atomic import atomic_folder, write_atomically, write_text_atomically


@pytest.fixture
def umask_022():
    previous = os.umask(0o022)
    yield
    os.umask(previous)


def test_written_file_has_the_umask_permissions(tmp_path, umask_022):
    path = write_text_atomically(tmp_path / "results.json", "{}")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_finished_folder_has_the_umask_permissions(tmp_path, umask_022):
    with atomic_folder(tmp_path / "scene", "the scene") as staging:
        (staging / "a.txt").write_text("a")
    assert stat.S_IMODE((tmp_path / "scene").stat().st_mode) == 0o755


def test_failed_write_leaves_nothing(tmp_path):
    def fail(tmp):
        tmp.write_text("half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_atomically(tmp_path / "map.pt", fail)
    assert list(tmp_path.iterdir()) == []


def test_work_folder_drops_a_killed_writers_temp_files_and_another_runs_state(tmp_path):
    from scrpriors.resumable import WorkFolder

    work = WorkFolder(tmp_path / "out", "run A")
    work.save("state.pt", {"round": 3})
    (work.folder / ".state.pt.x1y2.tmp").write_bytes(b"")
    again = WorkFolder(tmp_path / "out", "run A")
    assert again.load("state.pt") == {"round": 3} and not list(again.folder.glob("*.tmp"))
    other = WorkFolder(tmp_path / "out", "run B")
    assert other.load("state.pt") is None


def test_failed_folder_leaves_no_parent_folders_it_made(tmp_path):
    (tmp_path / "kept").mkdir()
    with pytest.raises(RuntimeError, match="interrupted"):
        with atomic_folder(tmp_path / "kept" / "new" / "deeper" / "out", "the output") as staging:
            (staging / "half.txt").write_text("half")
            raise RuntimeError("interrupted")
    assert list((tmp_path / "kept").iterdir()) == []


def test_folder_refuses_an_existing_path_or_a_file_parent_before_making_anything(tmp_path):
    (tmp_path / "out").mkdir()
    with pytest.raises(FileExistsError, match="out: already exists; choose a new folder for the output"):
        with atomic_folder(tmp_path / "out", "the output"):
            pass
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError, match="file is a file"):
        with atomic_folder(tmp_path / "file" / "sub" / "out", "the output"):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "out"]


def test_work_folder_that_is_a_file_is_refused_by_name(tmp_path):
    from scrpriors.resumable import WorkFolder

    (tmp_path / "scene.map.pt.work").write_text("not a folder")
    with pytest.raises(NotADirectoryError, match=r"scene\.map\.pt\.work: is a file.*move or delete it"):
        WorkFolder(tmp_path / "scene.map.pt", "run A")
