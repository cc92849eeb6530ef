//! The ROS 2 command line, as rcl reads it: everything between `--ros-args` and `--` (or the end)
//! is ROS's; `--params-file FILE`, `-p name:=value`, `-r from:=to` (with `__ns` and `__node`),
//! `--log-level LEVEL`, `--enclave NAME` (`-e`); several `--ros-args` sections may follow each other.

use super::RosError;
use std::path::PathBuf;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    pub params_files: Vec<PathBuf>,
    /// `-p name:=value`, the value still as written (YAML).
    pub params: Vec<(String, String)>,
    /// Topic remappings `from:=to`.
    pub remaps: Vec<(String, String)>,
    pub namespace: Option<String>,
    pub node_name: Option<String>,
    pub log_level: Option<String>,
    /// `--enclave NAME`: the SROS2 enclave (see `security`).
    pub enclave: Option<String>,
}

/// Splits the command line into the program's own arguments and the ROS arguments.
pub fn split_ros_args(
    args: impl IntoIterator<Item = String>,
) -> Result<(Vec<String>, RosArgs), RosError> {
    let mut own = Vec::new();
    let mut ros = RosArgs::default();
    let mut it = args.into_iter();
    let mut in_ros = false;
    let bad = |msg: String| RosError::Args(msg);
    while let Some(a) = it.next() {
        if !in_ros {
            if a == "--ros-args" {
                in_ros = true;
            } else {
                own.push(a);
            }
            continue;
        }
        let mut value = |flag: &str| {
            it.next()
                .ok_or_else(|| bad(format!("`{flag}` needs a value")))
        };
        match a.as_str() {
            "--ros-args" => {}
            "--" => in_ros = false,
            "--params-file" => ros
                .params_files
                .push(PathBuf::from(value("--params-file")?)),
            "-p" | "--param" => {
                let v = value(&a)?;
                let (name, val) = split_assignment(&v)
                    .ok_or_else(|| bad(format!("`{a} {v}`: expected name:=value")))?;
                ros.params.push((name.into(), val.into()));
            }
            "-r" | "--remap" => {
                let v = value(&a)?;
                let (from, to) = split_assignment(&v)
                    .ok_or_else(|| bad(format!("`{a} {v}`: expected from:=to")))?;
                if to.is_empty() {
                    return Err(bad(format!("`{a} {v}`: empty target")));
                }
                // `node_name:from:=to` names one node; this process has only one.
                let from = from.rsplit_once(':').map_or(from, |(_, f)| f);
                match from {
                    "__ns" => ros.namespace = Some(to.into()),
                    "__node" | "__name" => ros.node_name = Some(to.into()),
                    _ => ros.remaps.push((from.into(), to.into())),
                }
            }
            "--log-level" => ros.log_level = Some(value("--log-level")?),
            "-e" | "--enclave" => ros.enclave = Some(value(&a)?),
            "--enable-rosout-logs"
            | "--disable-rosout-logs"
            | "--enable-stdout-logs"
            | "--disable-stdout-logs"
            | "--enable-external-lib-logs"
            | "--disable-external-lib-logs" => {}
            other => return Err(bad(format!("unknown ROS argument `{other}`"))),
        }
    }
    Ok((own, ros))
}

fn split_assignment(s: &str) -> Option<(&str, &str)> {
    let (a, b) = s.split_once(":=")?;
    (!a.is_empty()).then_some((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split(s: &str) -> Result<(Vec<String>, RosArgs), RosError> {
        split_ros_args(s.split_whitespace().map(String::from))
    }

    #[test]
    fn reads_rcl_style_arguments() {
        let (own, ros) = split(
            "grasp_node --ros-args --params-file p.yaml -p top_k:=3 -r rgb/image:=/cam/color \
             -r __ns:=/robot -r __node:=grasps --log-level debug --enclave /robot/grasps",
        )
        .unwrap();
        assert_eq!(own, vec!["grasp_node"]);
        assert_eq!(ros.params_files, vec![PathBuf::from("p.yaml")]);
        assert_eq!(ros.params, vec![("top_k".into(), "3".into())]);
        assert_eq!(ros.remaps, vec![("rgb/image".into(), "/cam/color".into())]);
        assert_eq!(ros.namespace.as_deref(), Some("/robot"));
        assert_eq!(ros.node_name.as_deref(), Some("grasps"));
        assert_eq!(ros.log_level.as_deref(), Some("debug"));
        assert_eq!(ros.enclave.as_deref(), Some("/robot/grasps"));
        let (_, ros) = split("n --ros-args -e /a").unwrap();
        assert_eq!(ros.enclave.as_deref(), Some("/a"));
    }

    #[test]
    fn sections_and_terminator() {
        let (own, ros) = split("node --ros-args -p a:=1 -- --help --ros-args -p b:=x:=y").unwrap();
        assert_eq!(own, vec!["node", "--help"]);
        assert_eq!(ros.params[1], ("b".into(), "x:=y".into()));
    }

    #[test]
    fn mistakes_are_explained() {
        assert!(split("n --ros-args -p top_k").is_err());
        assert!(split("n --ros-args --params-file").is_err());
        assert!(split("n --ros-args --enclave").is_err());
        assert!(split("n --ros-args --frobnicate").is_err());
        assert!(split("n --ros-args -r :=x").is_err());
    }
}
