"""The writer's file object (lattice_solid/ordered_io.py): whatever HDF5 writes, reads and cuts,
a flush leaves on disk the bytes a plain file would hold, reads see the held writes, and a
flush whose writes past the end fail leaves the file as the last flush left it."""
from __future__ import annotations

import errno
import os

from hypothesis import given, settings, strategies as st

from lattice_solid.ordered_io import OrderedFile

op = st.one_of(
    st.tuples(st.just("write"), st.integers(0, 300), st.binary(min_size=1, max_size=80)),
    st.tuples(st.just("truncate"), st.integers(0, 400), st.none()),
    st.tuples(st.just("read"), st.integers(0, 400), st.integers(0, 100)),
    st.tuples(st.just("flush"), st.none(), st.none()))


def _plain(image: bytearray, at: int, data: bytes) -> None:
    """A plain file: a write past the end leaves zeros before it."""
    image.extend(bytes(max(0, at + len(data) - len(image))))
    image[at:at + len(data)] = data


@settings(max_examples=200, deadline=None)
@given(start=st.binary(max_size=200), ops=st.lists(op, max_size=30))
def test_flushes_hold_the_bytes_of_a_plain_file(tmp_path_factory, start, ops):
    path = tmp_path_factory.mktemp("o") / "f"
    path.write_bytes(start)
    image = bytearray(start)
    f = OrderedFile(path, create=False)
    for kind, at, arg in ops:
        if kind == "write":
            f.seek(at)
            f.write(arg)
            _plain(image, at, arg)
        elif kind == "truncate":  # HDF5 cuts (or extends) to its end of allocation
            f.truncate(at)
            del image[at:]
            image.extend(bytes(at - len(image)))
        elif kind == "read":
            f.seek(at)
            buf = bytearray(arg)
            assert f.readinto(buf) == arg
            assert bytes(buf) == bytes(image[at:at + arg]).ljust(arg, b"\0")
        else:
            f.flush()
            assert path.read_bytes() == bytes(image)
        f.seek(0, os.SEEK_END)
        assert f.tell() == len(image)
    f.close()
    assert path.read_bytes() == bytes(image)


def test_a_failed_flush_keeps_the_last_flush(tmp_path, monkeypatch):
    path = tmp_path / "f"
    f = OrderedFile(path, create=True)
    f.write(b"a" * 100)
    f.flush()
    f.seek(10)
    f.write(b"b" * 10)   # in place
    f.seek(100)
    f.write(b"c" * 50)   # past the end
    calls = []
    real = os.pwritev

    def full_disk(fd, buffers, at):
        calls.append(at)
        if at >= 100:  # the disk holds 120 bytes: 20 go, then ENOSPC
            if at < 120:
                return real(fd, [memoryview(buffers[0])[:120 - at]], at)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, buffers, at)

    monkeypatch.setattr(os, "pwritev", full_disk)
    try:
        f.flush()
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    else:
        raise AssertionError("the flush did not fail")
    assert calls[0] == 100  # the bytes past the end went first
    assert path.read_bytes() == b"a" * 100  # cut back, the in-place write never made
    f.seek(0)
    f.write(b"d")  # a broken file takes no more writes
    f.close()
    assert path.read_bytes() == b"a" * 100
