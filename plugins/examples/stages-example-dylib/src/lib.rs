//! Exports the example plugins as a library the host loads at run time
//! (`libslam_stages_example.so`). This file is all a plugin author writes for that.
slam_abi::export_plugin!(stages_example::plugins);
