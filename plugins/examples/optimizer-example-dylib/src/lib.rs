//! Exports the example optimizer as a library the host loads at run time
//! (`libslam_optimizer_example.so`). This file is all a plugin author writes for that.
slam_abi::export_plugin!(optimizer_example::plugins);
