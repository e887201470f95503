/*!
The plugin registry: every plugin a pipeline can name, built in or loaded from a library.

Built-in plugins are linked statically ([`builtins`]); the default run and the tests never
dlopen. External plugins are cdylibs exporting `slam_abi::export_plugin!`, found by path or
by name on the [`SearchPath`] and checked by abi_stable for a compatible layout and version
when loaded. A library is loaded only when a pipeline names it.

The registry also composes the chained scan matcher ([`chain`], `[scan_matcher] plugin =
"chain"`) from the scan matchers its steps name, built in or from libraries.
*/
pub mod builtins;
pub mod chain;
mod library;
mod registry;

pub use library::{SearchPath, library_file_name};
pub use registry::{HostError, PluginOrigin, Registry, load_pipeline};
