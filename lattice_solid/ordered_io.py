"""The H5MD writer's file on disk: HDF5's writes held until HDF5 flushes, then committed in an
order that a failed write cannot turn into an unreadable file.

HDF5 (through h5py's ``fileobj`` driver) writes a frame's new chunks and index nodes past the
file's end, and rewrites the superblock and object headers in place.  Left to itself it writes
the superblock's new end of file even when a write past the end failed (a full disk), and the
file is then shorter than its recorded end: HDF5 refuses to open it ("truncated file").  Here a
flush commits in three phases:

1. every byte past the file's committed end, as one contiguous write (no holes: an in-place
   write later never needs a new block);
2. the writes inside the committed end, in the order HDF5 made them (overwrites of allocated
   blocks: no new space on ext4, xfs, tmpfs; a copy-on-write file system may still need some);
3. the cut to HDF5's end of allocation, when it shrank.

A failure in phase 1 cuts the file back to its committed end and raises ``OSError``: the file is
as the last flush left it, every frame flushed before readable.  From then on the object drops
HDF5's writes and flushes (``broken``), so closing the HDF5 file cannot change the disk.
"""
from __future__ import annotations

import io
import os


class OrderedFile(io.RawIOBase):
    """``OrderedFile(path, create)``: a file-like object for ``h5py.File(obj, mode)``; ``create``
    truncates the file (mode "w"), else it is opened for update (mode "a" or "r+")."""

    def __init__(self, path, create: bool):
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:  # the lock HDF5 itself takes on a file it writes (other HDF5 programs see it), then the cut
            try:
                import fcntl
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except ImportError:  # pragma: no cover - no flock on this platform
                pass
            if create:
                os.ftruncate(self._fd, 0)
        except OSError:
            os.close(self._fd)
            raise
        self._size = os.fstat(self._fd).st_size  # bytes committed
        self._end = self._size                   # the file's end as HDF5 sees it
        self._keep = self._size                  # committed bytes not cut since the last flush
        self._pending: list[tuple[int, bytes]] = []
        self._pos = 0
        self.broken: OSError | None = None

    # ---------------------------------------------------------------- file-like API
    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        self._pos = offset if whence == os.SEEK_SET else (self._pos + offset if whence == os.SEEK_CUR
                                                          else self._end + offset)
        return self._pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buf) -> int:
        view = memoryview(buf).cast("B")
        n, pos = len(view), self._pos
        view[:] = b"\0" * n  # past the end reads as zeros (as HDF5's sec2 driver)
        have = max(0, min(n, min(self._size, self._keep) - pos))
        done = 0
        while done < have:
            k = os.preadv(self._fd, [view[done:have]], pos + done)
            if k == 0:
                break
            done += k
        for at, data in self._pending:  # held writes over the committed bytes, in order
            lo, hi = max(at, pos), min(at + len(data), pos + n)
            if lo < hi:
                view[lo - pos:hi - pos] = data[lo - at:hi - at]
        self._pos += n
        return n

    def write(self, data) -> int:
        data = bytes(data)
        if self.broken is None:
            self._pending.append((self._pos, data))
            self._end = max(self._end, self._pos + len(data))
        self._pos += len(data)
        return len(data)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else int(size)
        if self.broken is None:
            self._pending = [(at, data[:size - at]) for at, data in self._pending if at < size]
            self._end, self._keep = size, min(self._keep, size)
        return size

    def flush(self) -> None:
        if self.broken is not None or self.closed:
            return
        end, old = self._end, self._size
        tail, inside = [], []
        if self._keep < min(old, end):  # committed bytes cut and the end extended again: zeros
            inside.append((self._keep, bytes(min(old, end) - self._keep)))
        for at, data in self._pending:
            if at + len(data) > old and at < end:  # its bytes past the committed end
                lo = max(at, old)
                tail.append((lo, memoryview(data)[lo - at:end - at]))
            if at < old:
                inside.append((at, memoryview(data)[:old - at]))
        try:
            self._write_all(self._contiguous(tail, old, end), old)
        except OSError as exc:
            self.broken, self._pending = exc, []
            try:
                os.ftruncate(self._fd, old)  # shrinking needs no space
            except OSError:
                pass
            raise
        try:
            for at, data in inside:
                self._write_all([data], at)
            if end < old:
                os.ftruncate(self._fd, end)
        except OSError as exc:  # (not seen on a file system that overwrites in place)
            self.broken, self._pending = exc, []
            raise
        self._size, self._keep, self._pending = end, end, []

    def abandon(self) -> None:
        """Drop the writes held since the last flush, and every later one: the disk keeps the
        last flush's file."""
        if self.broken is None:
            self.broken = OSError("abandoned")
        self._pending = []

    def close(self) -> None:
        if not self.closed:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                super().close()

    @staticmethod
    def _contiguous(pieces, start: int, end: int) -> list:
        """The bytes start..end as buffers in order, zeros where no piece lies (``pieces`` in
        HDF5's order: where two overlap, the later wins)."""
        out, at = [], start
        for lo, data in sorted(pieces, key=lambda p: p[0]):
            if lo < at:  # two pieces overlap (rare): one image, the pieces laid in HDF5's order
                image = bytearray(end - start)
                for lo2, d in pieces:
                    image[lo2 - start:lo2 - start + len(d)] = d
                return [image]
            if lo > at:
                out.append(bytes(lo - at))
            out.append(data)
            at = lo + len(data)
        if at < end:
            out.append(bytes(end - at))
        return out

    def _write_all(self, buffers: list, at: int) -> None:
        buffers = [b for b in (memoryview(b).cast("B") for b in buffers) if len(b)]
        while buffers:
            k = os.pwritev(self._fd, buffers[:512], at)
            at += k
            while buffers and k >= len(buffers[0]):
                k -= len(buffers.pop(0))
            if k:
                buffers[0], k = buffers[0][k:], 0
