"""Build the installable extension zips, one per platform, with Blender's own extension CLI.

    .venv/bin/python tools/build_extension.py [--platforms linux-x64 ...] [--out dist] [--offline]

1. Downloads the scipy, libigl and cvxopt wheels for each platform and each Python in PYTHONS
   (versions pinned in that Python's requirements file) into ``wheels/<platform>/`` (gitignored;
   reused when present): ``pip download --only-binary=:all: --no-deps --python-version X.Y
   --platform TAG``. numpy is never bundled: Blender ships its own.
2. Stages the repository in ``build/extension/`` (a plain copy: the CLI skips symlinks) with the
   wheels under ``wheels/`` and a generated ``blender_manifest.toml``: the repository's manifest
   plus ``wheels = [...]`` and ``platforms = [...]``. At install time Blender keeps the wheels
   whose platform and Python tags match it (an abi3 wheel serves any newer Python), then the
   newest version per package, so one zip serves every Python in PYTHONS. The repository's
   manifest is never edited; its ``[build] paths_exclude_pattern`` keeps tests, benchmarks and
   tooling out.
3. Runs ``blender_ext.py build --split-platforms`` (from the bpy wheel) into ``dist/`` and
   ``blender_ext.py validate`` on every zip. Exit status non-zero on any failure.

Prints one line per zip: path, size, wheels.
"""

import argparse
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Blender's Python -> the requirements file pinning its wheels (3.11: Blender 4.2-5.0; 3.13: 5.1+).
PYTHONS = {"3.11": "py311-np1.txt", "3.13": "py313-bpy52.txt"}
PACKAGES = ("scipy", "libigl", "cvxopt")  # never numpy; cvxopt has no macOS wheel

# pip --platform tags per Blender platform. pip expands a macOS tag to the older versions
# (macosx_12_0 -> 11_0, 10_x) but not a manylinux one, so Linux lists its tags. Blender 4.2 needs
# glibc 2.28 on Linux and macOS 11.2+; scipy 1.14.1's arm64 wheel needs macOS 12 (its 14.0
# wheel is skipped).
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_12_0_arm64",),
    "macos-x64": ("macosx_11_0_x86_64",),
}

# Top-level entries never copied into the staging tree (outputs; dot entries: venvs, VCS).
STAGE_SKIP = {"out", "build", "dist", "wheels", "__pycache__"}


class BuildError(Exception):
    pass


def cli_path():
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy module is not installed: run this with .venv/bin/python "
                         "(make .venv/.requirements)")
    base = Path(list(spec.submodule_search_locations)[0])
    found = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"blender_ext.py not found under {base}")
    return found[-1]


def pins(python):
    """``{package: version}`` for PACKAGES from the requirements file of ``python``."""
    path = REPO / "requirements" / PYTHONS[python]
    found = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s;#]+)", line)
        if m and m.group(1).lower() in PACKAGES:
            found[m.group(1).lower()] = m.group(2)
    missing = set(PACKAGES) - set(found)
    if missing:
        raise BuildError(f"{path}: no '==' pin for {', '.join(sorted(missing))}")
    return found


def serves(wheel, python):
    """Whether Blender installs the wheel file on CPython ``python`` ("3.13"): its own tag, a
    major-only tag ("py3"), or a stable-ABI (abi3) wheel for an older 3.x."""
    py_tags, abi = wheel.removesuffix(".whl").split("-")[-3:-1]
    want = tuple(int(v) for v in python.split("."))
    for tag in py_tags.split("."):
        m = re.fullmatch(r"(?:cp|py)(\d)(\d*)", tag)
        if m is None:
            continue
        have = (int(m[1]), int(m[2])) if m[2] else (int(m[1]),)
        if have in (want, want[:1]) or ("abi3" in abi.split(".") and have[0] == want[0]
                                        and have <= want):
            return True
    return False


def cached_wheel(directory, package, version, python):
    name = package.replace("-", "_")
    hits = sorted(w for w in directory.glob(f"{name}-{version}-*.whl") if serves(w.name, python))
    return hits[0] if hits else None


def fetch(platform, python, versions, wheels_dir, offline=False, log=print):
    """Wheels for ``platform`` and ``python``: ``({package: Path}, [notes])``. A missing libigl
    or cvxopt wheel is a note (the add-on falls back to the numpy/scipy kernels, SuperLU); a
    missing scipy is an error."""
    directory = wheels_dir / platform
    directory.mkdir(parents=True, exist_ok=True)
    tags = PLATFORMS[platform]
    got, notes = {}, []
    where = f"{platform} Python {python}"
    for package in PACKAGES:
        version = versions[package]
        wheel = cached_wheel(directory, package, version, python)
        if wheel is None and not offline:
            cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check",
                   "--quiet", "--only-binary=:all:", "--no-deps", "--python-version", python,
                   "--implementation", "cp", *(a for t in tags for a in ("--platform", t)),
                   "-d", str(directory), f"{package}=={version}"]
            log(f"download {package}=={version} for {where} ({', '.join(tags)})")
            run = subprocess.run(cmd, capture_output=True, text=True)
            wheel = cached_wheel(directory, package, version, python)
            if wheel is None:
                err = (run.stderr.strip().splitlines() or ["pip failed"])[-1]
                if package == "scipy":
                    raise BuildError(f"no scipy=={version} wheel for {where}: {err}")
                notes.append(f"{where}: no {package}=={version} wheel ({err}); built without it")
                continue
        if wheel is None:
            if package == "scipy":
                raise BuildError(f"--offline and no cached scipy=={version} wheel for {where} "
                                 f"in {directory}")
            notes.append(f"{where}: no cached {package} wheel (--offline); built without it")
            continue
        got[package] = wheel
    return got, notes


def generated_manifest(wheels, platforms, source=REPO / "blender_manifest.toml"):
    """The repository manifest plus the generated keys, inserted before the first table."""
    text = source.read_text(encoding="utf-8")
    for key in ("wheels", "platforms"):
        if re.search(rf"^\s*{key}\s*=", text, re.M):
            raise BuildError(f"{source} sets '{key}' by hand; tools/build_extension.py generates it")
    if re.search(r"^\s*blender_version_max\s*=", text, re.M):
        raise BuildError(f"{source} sets 'blender_version_max': the zips serve every Blender "
                         "whose Python has wheels in PYTHONS")
    lines = ["", "# Generated by tools/build_extension.py (not in the repository's manifest).",
             "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]",
             "wheels = ["] + [f'  "./wheels/{w}",' for w in wheels] + ["]", ""]
    block = "\n".join(lines)
    m = re.search(r"^(?:#[^\n]*\n)*\[", text, re.M)  # before the first table and its comment
    return text[:m.start()] + block.lstrip("\n") + "\n" + text[m.start():] if m else text + block


def stage(stage_dir, wheel_paths, manifest_text):
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
    for entry in REPO.iterdir():
        if (entry.name in STAGE_SKIP or entry.name.startswith(".") or entry.is_symlink()
                or entry.name == "blender_manifest.toml"):
            continue
        if entry.is_dir():
            shutil.copytree(entry, stage_dir / entry.name, ignore=ignore, symlinks=True)
        else:
            shutil.copy2(entry, stage_dir / entry.name)
    wheels = stage_dir / "wheels"
    wheels.mkdir()
    for w in wheel_paths:
        try:
            os.link(w, wheels / w.name)
        except OSError:
            shutil.copy2(w, wheels / w.name)
    (stage_dir / "blender_manifest.toml").write_text(manifest_text, encoding="utf-8")


def blender_ext(*args):
    run = subprocess.run([sys.executable, str(cli_path()), *args], capture_output=True, text=True)
    return run.returncode, (run.stdout + run.stderr).strip()


def build(platforms=tuple(PLATFORMS), out=REPO / "dist", wheels_dir=REPO / "wheels",
          stage_dir=REPO / "build" / "extension", offline=False, log=print):
    """Build and validate one zip per platform. Returns ``[(zip Path, [wheel names]), ...]``
    and the notes (skipped wheels)."""
    unknown = set(platforms) - set(PLATFORMS)
    if unknown:
        raise BuildError(f"unknown platform(s) {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(PLATFORMS)}")
    versions = {python: pins(python) for python in PYTHONS}
    per_platform, notes = {}, []
    for platform in platforms:
        per_platform[platform] = set()
        for python in PYTHONS:
            got, n = fetch(platform, python, versions[python], Path(wheels_dir), offline, log)
            per_platform[platform] |= set(got.values())
            notes += n
    wheel_paths = sorted(set().union(*per_platform.values()), key=lambda p: p.name)
    stage(Path(stage_dir), wheel_paths, generated_manifest([w.name for w in wheel_paths], platforms))

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    code, text = blender_ext("build", "--source-dir", str(stage_dir), "--output-dir", str(out),
                             "--split-platforms")
    if code != 0:
        raise BuildError(f"blender_ext.py build failed:\n{text}")
    manifest = (REPO / "blender_manifest.toml").read_text(encoding="utf-8")
    ident = re.search(r'^id\s*=\s*"([^"]+)"', manifest, re.M).group(1)
    version = re.search(r'^version\s*=\s*"([^"]+)"', manifest, re.M).group(1)
    built = []
    for platform in platforms:
        zip_path = out / f"{ident}-{version}-{platform.replace('-', '_')}.zip"
        if not zip_path.is_file():
            raise BuildError(f"blender_ext.py did not write {zip_path}:\n{text}")
        code, vtext = blender_ext("validate", str(zip_path))
        if code != 0:
            raise BuildError(f"blender_ext.py validate {zip_path.name} failed:\n{vtext}")
        built.append((zip_path, sorted(w.name for w in per_platform[platform])))
    return built, notes


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--platforms", nargs="+", default=list(PLATFORMS), choices=list(PLATFORMS))
    p.add_argument("--out", default=str(REPO / "dist"), help="output directory (default dist/)")
    p.add_argument("--wheels", default=str(REPO / "wheels"), help="wheel cache (default wheels/)")
    p.add_argument("--stage", default=str(REPO / "build" / "extension"), help="staging directory")
    p.add_argument("--offline", action="store_true", help="use cached wheels only")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        built, notes = build(args.platforms, args.out, args.wheels, args.stage, args.offline)
    except BuildError as err:
        print(f"build_extension: {err}", file=sys.stderr)
        return 1
    for zip_path, wheels in built:
        print(f"{zip_path} {zip_path.stat().st_size / 1e6:.1f} MB: {', '.join(wheels)}")
    for note in notes:
        print(f"note: {note}")
    print(f"built and validated {len(built)} zips in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
