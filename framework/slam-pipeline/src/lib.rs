/*!
Pipeline files: one TOML table per stage, each naming a plugin and its parameters.

```toml
extends = "tinyslam.toml"          # optional; this file's keys win
name = "tinySLAM, finer grid"

[map_store]
plugin = "single"
resolution = 0.02
```

Loading is strict. Every problem is reported as `file:line:column: message`: TOML syntax,
unknown tables or keys (with the valid keys listed), wrong types, values out of range, unknown
plugins. Overrides from the command line (`--set stage.key=value`) are applied last.

A scan matcher table may instead chain matchers: `plugin = "chain"` and one
`[[scan_matcher.steps]]` table per matcher, each with its plugin and that plugin's keys
([`chain`](crate::chain_steps), addressed as `scan_matcher.steps.N.KEY` by `--set` and sweeps).

A map store that closes loops takes a `[loop_closure]` table: the role's own keys and its
scan matchers as `[[loop_closure.steps]]` (the search, then refinements), written and
validated as a chain's steps; a store that declares `closes_loops` and is given none gets
Cartographer's constraint builder ([`DEFAULT_LOOP_CLOSURE`]).

This crate knows plugins only through the [`PluginCatalog`] trait, so validation works the same
for built-ins and for plugins loaded from libraries.
*/
mod chain;
mod document;
mod loop_closure;
mod resolve;

pub use chain::{CHAIN, STEPS, chain_steps, is_chain};
pub use document::{
    DroppedParams, Origin, PipelineDoc, Setting, StageTable, TOP_LEVEL_KEYS, names_a_file,
    split_step_key,
};
pub use loop_closure::{DEFAULT_LOOP_CLOSURE, LOOP_CLOSURE, ResolvedLoopClosure};
pub use resolve::{
    PipelineError, PluginCatalog, ResolvedPipeline, ResolvedStage, host_keys, resolve,
};
