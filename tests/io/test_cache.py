
import pytest

from pipeline.io.atomic import atomic_dir
from pipeline.io.cache import cache_root
from pipeline.io.hashing import hash_json
from pipeline.mesh.load import mesh_content_hash
from pipeline.errors import UserError


def test_atomic_dir_success_and_failure(tmp_path):
    final = tmp_path / "stage-abc"
    with pytest.raises(RuntimeError):
        with atomic_dir(final) as tmp:
            (tmp / "half.txt").write_text("x")
            raise RuntimeError("killed")
    assert not final.exists()
    assert list(tmp_path.iterdir()) == []
    with atomic_dir(final) as tmp:
        (tmp / "done.txt").write_text("ok")
        assert not final.exists()
    assert (final / "done.txt").read_text() == "ok"


def test_cache_root_env(monkeypatch, tmp_path):
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "c"))
    assert cache_root() == (tmp_path / "c").resolve()
    monkeypatch.delenv("WIR3D_CACHE")
    assert cache_root().name == "cache"


def test_hash_json_stable_and_sensitive():
    assert hash_json({"a": 1, "b": [1, 2]}) == hash_json({"b": [1, 2], "a": 1})
    assert hash_json({"a": 1}) != hash_json({"a": 2})


def test_mesh_hash_includes_texture(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nmap_Kd tex.png\n")
    (tmp_path / "tex.png").write_bytes(b"one")
    obj = tmp_path / "m.obj"
    obj.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    h1 = mesh_content_hash(obj)
    (tmp_path / "tex.png").write_bytes(b"two")
    assert mesh_content_hash(obj) != h1


def test_mesh_hash_errors(tmp_path):
    with pytest.raises(UserError, match="not found"):
        mesh_content_hash(tmp_path / "missing.obj")
    with pytest.raises(UserError, match="not a file"):
        mesh_content_hash(tmp_path)
