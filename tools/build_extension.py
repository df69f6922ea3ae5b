"""Build the installable extension zips, one per platform, with Blender's own extension CLI.

    .venv/bin/python tools/build_extension.py [--platforms linux-x64 ...] [--out dist] [--offline]

1. Downloads the scipy, libigl and cvxopt wheels (versions pinned in requirements/py311-np1.txt) for each
   platform and CPython 3.11 into ``wheels/<platform>/`` (gitignored; reused when present):
   ``pip download --only-binary=:all: --no-deps --python-version 3.11 --platform TAG``. numpy is
   never bundled: Blender ships its own (1.2x in 4.2-5.0).
2. Stages the repository in ``build/extension/`` (a plain copy: the CLI skips symlinks) with the
   wheels under ``wheels/`` and a generated ``blender_manifest.toml``: the repository's manifest
   plus ``wheels = [...]``, ``platforms = [...]`` and ``blender_version_max`` (the cp311 wheels
   do not load in Blender 5.1+, which moved to Python 3.13). The repository's manifest is never
   edited; its ``[build] paths_exclude_pattern`` keeps tests, benchmarks and tooling out.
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
PYTHON_VERSION = "3.11"  # Blender 4.2-4.5 and 5.0
BLENDER_VERSION_MAX = "5.1.0"  # exclusive: 5.1 uses Python 3.13
PACKAGES = ("scipy", "libigl", "cvxopt")  # never numpy; cvxopt has no macOS cp311 wheel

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

# Top-level entries never copied into the staging tree (environments, outputs, VCS).
STAGE_SKIP = {".git", ".venv", ".venv-np2", "out", "build", "dist", "wheels", ".pytest_cache",
              "__pycache__"}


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


def pins(path=REPO / "requirements" / "py311-np1.txt"):
    """``{package: version}`` for PACKAGES from the requirements file."""
    found = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s;#]+)", line)
        if m and m.group(1).lower() in PACKAGES:
            found[m.group(1).lower()] = m.group(2)
    missing = set(PACKAGES) - set(found)
    if missing:
        raise BuildError(f"{path}: no '==' pin for {', '.join(sorted(missing))}")
    return found


def cached_wheel(directory, package, version):
    name = package.replace("-", "_")
    hits = sorted(directory.glob(f"{name}-{version}-*.whl"))
    return hits[0] if hits else None


def fetch(platform, versions, wheels_dir, offline=False, log=print):
    """Wheels for ``platform``: ``({package: Path}, [notes])``. A missing libigl or cvxopt wheel
    is a note (the add-on falls back to the numpy/scipy kernels, SuperLU); a missing scipy is an
    error."""
    directory = wheels_dir / platform
    directory.mkdir(parents=True, exist_ok=True)
    tags = PLATFORMS[platform]
    got, notes = {}, []
    for package in PACKAGES:
        version = versions[package]
        wheel = cached_wheel(directory, package, version)
        if wheel is None and not offline:
            cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check",
                   "--quiet", "--only-binary=:all:", "--no-deps", "--python-version",
                   PYTHON_VERSION, "--implementation", "cp",
                   *(a for t in tags for a in ("--platform", t)), "-d", str(directory),
                   f"{package}=={version}"]
            log(f"download {package}=={version} for {platform} ({', '.join(tags)})")
            run = subprocess.run(cmd, capture_output=True, text=True)
            wheel = cached_wheel(directory, package, version)
            if wheel is None:
                err = (run.stderr.strip().splitlines() or ["pip failed"])[-1]
                if package == "scipy":
                    raise BuildError(f"no scipy=={version} wheel for {platform}: {err}")
                notes.append(f"{platform}: no {package}=={version} wheel ({err}); built without it")
                continue
        if wheel is None:
            if package == "scipy":
                raise BuildError(f"--offline and no cached scipy=={version} wheel in {directory}")
            notes.append(f"{platform}: no cached {package} wheel (--offline); built without it")
            continue
        got[package] = wheel
    return got, notes


def generated_manifest(wheels, platforms, source=REPO / "blender_manifest.toml"):
    """The repository manifest plus the generated keys, inserted before the first table."""
    text = source.read_text(encoding="utf-8")
    for key in ("wheels", "platforms", "blender_version_max"):
        if re.search(rf"^\s*{key}\s*=", text, re.M):
            raise BuildError(f"{source} sets '{key}' by hand; tools/build_extension.py generates it")
    lines = ["", "# Generated by tools/build_extension.py (not in the repository's manifest).",
             f'blender_version_max = "{BLENDER_VERSION_MAX}"',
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
        if entry.name in STAGE_SKIP or entry.name == "blender_manifest.toml" or entry.is_symlink():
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
    versions = pins()
    per_platform, notes = {}, []
    for platform in platforms:
        got, n = fetch(platform, versions, Path(wheels_dir), offline, log)
        per_platform[platform] = got
        notes += n
    wheel_paths = sorted({w for got in per_platform.values() for w in got.values()},
                         key=lambda p: p.name)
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
        built.append((zip_path, sorted(w.name for w in per_platform[platform].values())))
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
