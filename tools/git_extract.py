"""Write one folder of a git repository's commit to disk, from its git directory alone.

    python tools/git_extract.py GIT_DIR FOLDER OUT [--commit HEAD]

``git archive`` and ``git checkout`` stop at the first blob a partial copy lacks; a stored
snapshot of gym_torcs lacks a few large 3D models of tracks this project never races on (and
one car texture, which tools/build_torcs.sh puts back). So every blob that can be read is
written, every one that cannot is left as an empty file, and their paths are printed.
"""
import argparse
import os
import subprocess
import sys


def tree_entries(git_dir, commit, folder):
    """(mode, sha, path) of every file under folder at commit."""
    listing = subprocess.run(["git", "--git-dir", git_dir, "ls-tree", "-r", "-z", commit, "--",
                              folder], capture_output=True, check=True).stdout
    entries = []
    for record in listing.split(b"\0"):
        if not record:
            continue
        meta, path = record.split(b"\t", 1)
        mode, kind, sha = meta.decode().split()
        if kind == "blob":                  # "commit" entries are submodules: nothing to write
            entries.append((mode, sha, path.decode("utf-8", "surrogateescape")))
    return entries


def extract(git_dir, commit, folder, out):
    """Writes the files; returns the paths whose blobs the git directory lacks."""
    entries = tree_entries(git_dir, commit, folder)
    if not entries:
        raise SystemExit(f"git_extract.py: no files under {folder!r} at {commit} in {git_dir}")
    # one `git cat-file --batch` for all blobs: thousands of processes would take minutes
    batch = subprocess.Popen(["git", "--git-dir", git_dir, "cat-file", "--batch"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    missing = []
    for mode, sha, path in entries:
        batch.stdin.write(f"{sha}\n".encode())
        batch.stdin.flush()
        header = batch.stdout.readline().decode().split()
        if header[-1] == "missing":
            data = None
        else:
            data = batch.stdout.read(int(header[2]))
            batch.stdout.read(1)            # the newline after each object
        dst = os.path.join(out, path)
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        if mode == "120000" and data is not None:
            os.symlink(data.decode(), dst)
            continue
        with open(dst, "wb") as f:
            f.write(data or b"")
        if mode == "100755":
            os.chmod(dst, 0o755)
        if data is None:
            missing.append(path)
    batch.stdin.close()
    batch.wait()
    return len(entries), missing


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("git_dir")
    parser.add_argument("folder")
    parser.add_argument("out")
    parser.add_argument("--commit", default="HEAD")
    args = parser.parse_args()
    n, missing = extract(args.git_dir, args.commit, args.folder, args.out)
    print(f"{n} files of {args.folder} written to {args.out}; {len(missing)} absent from the "
          f"git directory, left empty:")
    for path in missing:
        print(f"  {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
