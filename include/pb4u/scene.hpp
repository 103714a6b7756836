#pragma once
/// Scene files (TOML): the garment, body and motion, pins, material, gravity and wind, the solver,
/// frames, frame rate and outputs, read into the one description of a run (pb4u::RunSettings).
/// See assets/scene.toml for a commented example.
#include <filesystem>
#include <string>

#include "pb4u/run_settings.hpp"

namespace pb4u {

/// Reads and checks a scene file into the settings of a run, its files named but not yet read
/// (pb4u::load_inputs reads them). Relative paths are relative to the file's folder. Unknown keys,
/// wrong types, bad values and missing files raise pb4u::Error naming the key, the file and the line.
RunSettings load_scene(const std::filesystem::path& path);

/// The same for scene text; `path` names it in errors and relative paths are relative to its folder.
RunSettings load_scene_text(const std::string& text, const std::filesystem::path& path);

}  // namespace pb4u
