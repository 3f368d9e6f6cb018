"""A cached plant FMU is found by its recipe (no model construction) and only when every input is the same."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import fmu_plant.build as build
from fmu_plant.build import build_fmu, package_files, recipe_key
from fmu_plant.model import ModelSpec


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TENTACLE_COSIM_CACHE", str(tmp_path))
    return tmp_path


@pytest.fixture
def models(monkeypatch):
    """Counts the plant models built (what a cache hit by recipe must not need)."""
    built = []
    real = build.PlantModel

    def spy(spec):
        built.append(spec)
        return real(spec)

    monkeypatch.setattr(build, "PlantModel", spy)
    return built


def test_a_cache_hit_builds_no_model_and_damaged_entries_fall_back(cache, models, capsys):
    spec = ModelSpec(1, 2, "lightweight")
    first = build_fmu(spec, "2")
    assert not first.cached and models == [spec]
    (recipe,) = (cache / "fmu").glob("recipe-*.json")
    models.clear()
    again = build_fmu(spec, "2")
    assert again.cached and again.path == first.path and models == []
    out = build_fmu(spec, "2", output=cache / "copy.fmu")
    assert out.path.read_bytes() == first.path.read_bytes() and models == []
    # A corrupt recipe: the full key is computed (the model built), the FMU found, the recipe written again.
    recipe.write_text('{"fmu": "Tentacle')
    assert build_fmu(spec, "2").path == first.path and models == [spec]
    assert "is corrupt" in capsys.readouterr().err
    models.clear()
    assert build_fmu(spec, "2").cached and models == []
    # A recipe that points outside the cache's FMUs, or to a missing one, is not followed.
    for target in ("../copy.fmu", "missing.fmu", 42):
        build.store_json_entry(recipe, {"fmu": target})
        models.clear()
        assert build_fmu(spec, "2").path == first.path and models == [spec]
    # force rebuilds whatever the recipe says.
    models.clear()
    assert not build_fmu(spec, "2", force=True).cached and models == [spec]


def test_the_recipe_changes_with_every_input(tmp_path):
    spec = ModelSpec(2, 7, "lightweight")
    key = recipe_key(spec, "2")
    others = [recipe_key(ModelSpec(2, 6, "lightweight"), "2"), recipe_key(ModelSpec(2, 7, "distributed"), "2"),
              recipe_key(ModelSpec(1, 7, "lightweight"), "2"), recipe_key(spec, "3"),
              recipe_key(spec, "2", ("-fsanitize=address",))]
    assert recipe_key(spec, "2") == key and len({key, *others}) == 6
    # Every file of the package counts: one byte changed in a copy of it changes its part of the key.
    package = Path(build.__file__).resolve().parent
    copy = tmp_path / "fmu_plant"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert package_files(copy) == package_files(package)
    names = package_files(copy)[::2]
    assert {"model.py", "variables.py", "build.py", "c/core.c", "c/core_common.c", "c/core_common.h",
            "c/discrete/core.c", "c/fmi2_wrapper.c"} <= set(names)
    for name in ("model.py", "c/core.c", "c/core_common.c", "paper.py"):
        path = copy / name
        original = path.read_bytes()
        path.write_bytes(original.replace(b"0", b"1", 1))
        assert package_files(copy) != package_files(package), name
        path.write_bytes(original)
    (copy / "c" / "extra.h").write_text("/* a new file */\n")
    assert package_files(copy) != package_files(package)


def test_a_model_description_is_parsed_again_when_its_file_changes(plant_fmu, tmp_path):
    import zipfile

    from cosim.fmu_block import FmuSignalError, read_description

    fmu = tmp_path / "plant.fmu"
    shutil.copyfile(plant_fmu(), fmu)
    first = read_description(fmu)
    assert read_description(fmu) is first  # one parse per version of the file
    with zipfile.ZipFile(plant_fmu()) as src, zipfile.ZipFile(tmp_path / "new.fmu", "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'description="', b'description="changed: ', 1)
            dst.writestr(item, data)
    (tmp_path / "new.fmu").replace(fmu)
    changed = read_description(fmu)
    assert changed is not first and changed.description.startswith("changed: ")
    fmu.write_bytes(b"not a zip archive")
    with pytest.raises(FmuSignalError, match="not a valid FMU"):
        read_description(fmu)
