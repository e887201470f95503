/*!
The plugin registry: every plugin a pipeline can name, built in or loaded from a library.

Built-in plugins are linked statically ([`builtins`]); the default run and the tests never
dlopen. External plugins are cdylibs exporting `slam_abi::export_plugin!`, found by path or
by name on the [`SearchPath`] and checked by abi_stable for a compatible layout and version
when loaded. A library is loaded only when a pipeline names it.

[`build_stages`] turns a resolved pipeline into the engine's [`slam_engine::Stages`], host keys
(`[optimizer] certify` and `fallback`, the `[scan_matcher]` retry and range keys) applied: the
one assembly the CLI, the conformance checks and the tests share.

The registry also composes the chained scan matcher ([`chain`], `[scan_matcher] plugin =
"chain"`) from the scan matchers its steps name, built in or from libraries.
*/
mod assemble;
pub mod builtins;
pub mod chain;
mod library;
mod registry;

pub use assemble::{build_stages, build_stages_with};
pub use library::{SearchPath, library_file_name};
pub use registry::{HostError, PluginOrigin, Registry, load_pipeline};
