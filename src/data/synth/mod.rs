//! Synthetic table-top scenes written in Cornell format.
