//! SROS2 security as rcl sets it up: `ROS_SECURITY_ENABLE`, `ROS_SECURITY_STRATEGY`, the keystore
//! (`ROS_SECURITY_KEYSTORE`) and the enclave (`--enclave`, `ROS_SECURITY_ENCLAVE_OVERRIDE`),
//! resolved to the enclave folder whose files configure RustDDS's DDS Security plugins.

use std::path::{Path, PathBuf};
use thiserror::Error;

/// The files `ros2 security create_enclave` puts in an enclave folder, all required (as
/// rmw_dds_common's security file lookup requires them); the CRL is optional and not read.
pub const ENCLAVE_FILES: [&str; 6] = [
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
];

/// The enclave when neither `--enclave` nor `ROS_SECURITY_ENCLAVE_OVERRIDE` names one (rcl's).
pub const DEFAULT_ENCLAVE: &str = "/";

#[derive(Debug, Clone, Error, PartialEq)]
pub enum SecurityError {
    #[error("enclave name `{0}` is not valid: an absolute name such as /robot/grasp_detector (letters, digits and underscores between slashes)")]
    EnclaveName(String),
    #[error("ROS_SECURITY_KEYSTORE is not set: no keystore to find enclave {enclave} in")]
    NoKeystore { enclave: String },
    #[error("enclave {enclave}: no folder {}", dir.display())]
    NoEnclave { enclave: String, dir: PathBuf },
    #[error("enclave {enclave} ({}): missing {file}", dir.display())]
    MissingFile {
        enclave: String,
        dir: PathBuf,
        file: &'static str,
    },
    #[error("enclave {enclave} ({}): DDS Security refused its files: {reason}", dir.display())]
    Refused {
        enclave: String,
        dir: PathBuf,
        reason: String,
    },
}

/// What `ROS_SECURITY_STRATEGY` asks for when the enclave's files cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// Refuse to start (`Enforce`).
    Enforce,
    /// Start without security, with a warning (anything else, as rcl reads it).
    Permissive,
}

/// An enclave whose files are all present.
#[derive(Debug, Clone, PartialEq)]
pub struct Enclave {
    pub name: String,
    pub dir: PathBuf,
    pub strategy: Strategy,
}

/// How the node joins DDS.
#[derive(Debug, Clone, PartialEq)]
pub enum Security {
    /// `ROS_SECURITY_ENABLE` is not `true`.
    Disabled,
    /// Enabled, Permissive, but no usable enclave: unsecured, for the reason given.
    Unsecured(SecurityError),
    /// Authenticated, access-controlled and encrypted as the enclave's governance says.
    Enclave(Enclave),
}

/// Resolves security from the environment as rcl does: enabled only when `ROS_SECURITY_ENABLE`
/// is exactly `true`, enforced only when `ROS_SECURITY_STRATEGY` is exactly `Enforce`; a
/// non-empty `ROS_SECURITY_ENCLAVE_OVERRIDE` wins over `--enclave` (`enclave_arg`), and the
/// enclave `/a/b` is `$ROS_SECURITY_KEYSTORE/enclaves/a/b`.
pub fn resolve(
    env: impl Fn(&str) -> Option<String>,
    enclave_arg: Option<&str>,
) -> Result<Security, SecurityError> {
    if env("ROS_SECURITY_ENABLE").as_deref() != Some("true") {
        return Ok(Security::Disabled);
    }
    let strategy = match env("ROS_SECURITY_STRATEGY").as_deref() {
        Some("Enforce") => Strategy::Enforce,
        _ => Strategy::Permissive,
    };
    match find_enclave(&env, enclave_arg) {
        Ok((name, dir)) => Ok(Security::Enclave(Enclave {
            name,
            dir,
            strategy,
        })),
        // A bad name is a mistake on the command line, not a missing file: refused either way.
        Err(e @ SecurityError::EnclaveName(_)) => Err(e),
        Err(e) if strategy == Strategy::Enforce => Err(e),
        Err(e) => Ok(Security::Unsecured(e)),
    }
}

/// Resolves from the process environment.
pub fn from_env(enclave_arg: Option<&str>) -> Result<Security, SecurityError> {
    resolve(|k| std::env::var(k).ok(), enclave_arg)
}

fn find_enclave(
    env: &impl Fn(&str) -> Option<String>,
    enclave_arg: Option<&str>,
) -> Result<(String, PathBuf), SecurityError> {
    let name = env("ROS_SECURITY_ENCLAVE_OVERRIDE")
        .filter(|s| !s.is_empty())
        .or_else(|| enclave_arg.map(String::from))
        .unwrap_or_else(|| DEFAULT_ENCLAVE.into());
    if !valid_enclave_name(&name) {
        return Err(SecurityError::EnclaveName(name));
    }
    let keystore = env("ROS_SECURITY_KEYSTORE")
        .filter(|s| !s.is_empty())
        .ok_or_else(|| SecurityError::NoKeystore {
            enclave: name.clone(),
        })?;
    let dir = enclave_dir(Path::new(&keystore), &name);
    if !dir.is_dir() {
        return Err(SecurityError::NoEnclave { enclave: name, dir });
    }
    for file in ENCLAVE_FILES {
        if !dir.join(file).is_file() {
            return Err(SecurityError::MissingFile {
                enclave: name,
                dir,
                file,
            });
        }
    }
    Ok((name, dir))
}

/// `keystore/enclaves` for `/`, `keystore/enclaves/a/b` for `/a/b`.
pub fn enclave_dir(keystore: &Path, name: &str) -> PathBuf {
    let mut dir = keystore.join("enclaves");
    for part in name.split('/').filter(|p| !p.is_empty()) {
        dir.push(part);
    }
    dir
}

/// rcl's rule for enclave names (that of namespaces): `/`, or `/`-separated tokens of ASCII
/// letters, digits and underscores, none starting with a digit, no empty token, no trailing
/// slash. It also keeps `..` and the like out of the keystore path.
pub fn valid_enclave_name(name: &str) -> bool {
    if name == "/" {
        return true;
    }
    let Some(rest) = name.strip_prefix('/') else {
        return false;
    };
    rest.split('/').all(|token| {
        !token.is_empty()
            && !token.starts_with(|c: char| c.is_ascii_digit())
            && token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Extra environment and the `--enclave` argument of one case.
    type Case<'a> = (Vec<(&'a str, &'a str)>, Option<&'a str>);

    fn env_of(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let map: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| map.get(k).cloned()
    }

    /// A keystore with `enclaves/<name>` holding every file but `leave_out`.
    fn keystore(name: &str, leave_out: Option<&str>) -> tempfile::TempDir {
        let ks = tempfile::tempdir().unwrap();
        let dir = enclave_dir(ks.path(), name);
        std::fs::create_dir_all(&dir).unwrap();
        for f in ENCLAVE_FILES.iter().filter(|f| Some(**f) != leave_out) {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        ks
    }

    #[test]
    fn disabled_unless_exactly_true() {
        for enable in [None, Some("1"), Some("True"), Some("yes"), Some("")] {
            let mut pairs = vec![("ROS_SECURITY_STRATEGY", "Enforce")];
            if let Some(e) = enable {
                pairs.push(("ROS_SECURITY_ENABLE", e));
            }
            assert_eq!(
                resolve(env_of(&pairs), None),
                Ok(Security::Disabled),
                "{enable:?}"
            );
        }
    }

    #[test]
    fn finds_the_enclave_from_the_argument_or_the_override() {
        let ks = keystore("/robot/grasps", None);
        let root = ks.path().to_str().unwrap();
        let base = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_KEYSTORE", root),
        ];
        let want = Security::Enclave(Enclave {
            name: "/robot/grasps".into(),
            dir: ks.path().join("enclaves/robot/grasps"),
            strategy: Strategy::Enforce,
        });
        assert_eq!(
            resolve(env_of(&base), Some("/robot/grasps")),
            Ok(want.clone())
        );
        let mut with_override = base.to_vec();
        with_override.push(("ROS_SECURITY_ENCLAVE_OVERRIDE", "/robot/grasps"));
        assert_eq!(resolve(env_of(&with_override), Some("/other")), Ok(want));
        // An empty override is no override.
        with_override.pop();
        with_override.push(("ROS_SECURITY_ENCLAVE_OVERRIDE", ""));
        assert!(matches!(
            resolve(env_of(&with_override), Some("/other")),
            Err(SecurityError::NoEnclave { enclave, .. }) if enclave == "/other"
        ));
    }

    #[test]
    fn the_root_enclave_is_the_default() {
        let ks = keystore("/", None);
        let env = env_of(&[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", ks.path().to_str().unwrap()),
        ]);
        assert_eq!(
            resolve(env, None),
            Ok(Security::Enclave(Enclave {
                name: "/".into(),
                dir: ks.path().join("enclaves"),
                strategy: Strategy::Permissive,
            }))
        );
    }

    #[test]
    fn enforce_refuses_what_permissive_runs_unsecured() {
        let ks = keystore("/grasps", Some("permissions.p7s"));
        let root = ks.path().to_str().unwrap().to_string();
        let cases: Vec<Case> = vec![
            (vec![], Some("/grasps")),                                 // no keystore
            (vec![("ROS_SECURITY_KEYSTORE", "")], Some("/grasps")),    // empty keystore
            (vec![("ROS_SECURITY_KEYSTORE", &root)], Some("/none")),   // no such enclave
            (vec![("ROS_SECURITY_KEYSTORE", &root)], Some("/grasps")), // a file missing
        ];
        for (extra, arg) in cases {
            let mut enforce = vec![
                ("ROS_SECURITY_ENABLE", "true"),
                ("ROS_SECURITY_STRATEGY", "Enforce"),
            ];
            enforce.extend(extra.iter().cloned());
            let err = resolve(env_of(&enforce), arg).unwrap_err();
            let mut permissive = enforce.clone();
            permissive[1] = ("ROS_SECURITY_STRATEGY", "Permissive");
            assert_eq!(
                resolve(env_of(&permissive), arg),
                Ok(Security::Unsecured(err.clone()))
            );
            // Any other strategy is Permissive too, as rcl reads it.
            permissive.remove(1);
            assert_eq!(
                resolve(env_of(&permissive), arg),
                Ok(Security::Unsecured(err))
            );
        }
        let mut enforce = vec![
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_KEYSTORE", root.as_str()),
        ];
        assert_eq!(
            resolve(env_of(&enforce), Some("/grasps")),
            Err(SecurityError::MissingFile {
                enclave: "/grasps".into(),
                dir: ks.path().join("enclaves/grasps"),
                file: "permissions.p7s",
            })
        );
        enforce.pop();
        assert_eq!(
            resolve(env_of(&enforce), Some("/grasps")),
            Err(SecurityError::NoKeystore {
                enclave: "/grasps".into()
            })
        );
    }

    #[test]
    fn bad_enclave_names_are_refused_in_both_strategies() {
        let ks = keystore("/grasps", None);
        for strategy in ["Enforce", "Permissive"] {
            for name in [
                "grasps",
                "/grasps/",
                "/../grasps",
                "//grasps",
                "/1st",
                "/a b",
                "",
            ] {
                let env = env_of(&[
                    ("ROS_SECURITY_ENABLE", "true"),
                    ("ROS_SECURITY_STRATEGY", strategy),
                    ("ROS_SECURITY_KEYSTORE", ks.path().to_str().unwrap()),
                ]);
                assert_eq!(
                    resolve(env, Some(name)),
                    Err(SecurityError::EnclaveName(name.into())),
                    "{strategy} {name:?}"
                );
            }
        }
    }

    #[test]
    fn enclave_names() {
        for ok in ["/", "/a", "/robot/grasp_detector", "/_x/y2"] {
            assert!(valid_enclave_name(ok), "{ok}");
        }
        for bad in ["", "a", "/a/", "/a//b", "/a/..", "/a.b", "/2a", "/a-b"] {
            assert!(!valid_enclave_name(bad), "{bad}");
        }
        assert_eq!(
            enclave_dir(Path::new("/ks"), "/a/b"),
            PathBuf::from("/ks/enclaves/a/b")
        );
        assert_eq!(
            enclave_dir(Path::new("/ks"), "/"),
            PathBuf::from("/ks/enclaves")
        );
    }
}
