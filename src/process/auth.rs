//! `--auth FILE`: zenoh's user/password link authentication with one password per role,
//! and the access-control rules every daemon enforces with it.
//!
//! The file is zenoh's own dictionary format, one `user:password` per line, with exactly
//! the three roles as users: `coordinator`, `daemon` and `node`. Each process proves its
//! role's password when it connects; a daemon accepts only the file's users. The rules
//! then let each role put only on its own keys: the coordinator alone on a daemon's
//! commands (it talks to every daemon directly, so no command is ever forwarded between
//! daemons), nobody on a daemon's statuses (a daemon publishes its own), only nodes and
//! daemons on a run's streams, and no node on the tokens that say a daemon or a
//! coordinator is alive.
//!
//! With `--tls-dir DIR` the roles are certificates instead: the lab's CA signs one
//! certificate per role, whose common name is `dallebot-<role>`, and the same rules judge
//! each link by the name its certificate proved.

use super::{TlsPaths, setup_err};
use crate::executor::RunError;
use dallebot_shm::net::Credentials;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Who a process is on the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Coordinator,
    Daemon,
    Node,
}

impl Role {
    const ALL: [Role; 3] = [Role::Coordinator, Role::Daemon, Role::Node];

    /// The role's name: its user in the password file, its files in a `--tls-dir`.
    fn user(self) -> &'static str {
        match self {
            Role::Coordinator => "coordinator",
            Role::Daemon => "daemon",
            Role::Node => "node",
        }
    }
}

/// A checked `--auth` file.
#[derive(Clone)]
pub struct AuthFile {
    path: PathBuf,
    passwords: BTreeMap<String, String>,
}

impl AuthFile {
    /// Reads and checks `path`: only the owner may read it, every line is `role:password`
    /// for one of the three roles, each role once, no password empty.
    pub fn load(path: &Path) -> Result<AuthFile, RunError> {
        let at = |what: String| setup_err(format!("{}: {what}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| at(e.to_string()))?;
        check_private(path).map_err(at)?;
        let passwords = parse(&text).map_err(at)?;
        Ok(AuthFile {
            path: path.to_owned(),
            passwords,
        })
    }

    /// What a process of `role` proves when it connects; a daemon also accepts the file's
    /// users.
    pub fn credentials(&self, role: Role) -> Credentials {
        Credentials {
            user: role.user().to_owned(),
            password: self.passwords[role.user()].clone(),
            dictionary: (role == Role::Daemon).then(|| self.path.clone()),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The certificate and key of `role` in a `--tls-dir` (`ca.pem`, `<role>.pem`,
/// `<role>.key`), with certificates required from both ends.
pub fn role_tls(dir: &Path, role: Role) -> Result<TlsPaths, RunError> {
    let tls = TlsPaths {
        ca: dir.join("ca.pem"),
        cert: dir.join(format!("{}.pem", role.user())),
        key: dir.join(format!("{}.key", role.user())),
        mutual: true,
    };
    for file in [&tls.ca, &tls.cert, &tls.key] {
        if !file.is_file() {
            return Err(setup_err(format!(
                "{}: no such file; a --tls-dir holds the lab's ca.pem and, for each of coordinator, daemon and node, <role>.pem (common name dallebot-<role>) and <role>.key",
                file.display()
            )));
        }
    }
    check_private(&tls.key).map_err(|e| setup_err(format!("{}: {e}", tls.key.display())))?;
    Ok(tls)
}

/// A password file others can read is no secret: refused, with the fix.
fn check_private(path: &Path) -> Result<(), String> {
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(path)
        .map_err(|e| e.to_string())?
        .permissions()
        .mode();
    if mode & 0o077 != 0 {
        return Err(format!(
            "readable by others (mode {:o}): run `chmod 600 {}`",
            mode & 0o777,
            path.display()
        ));
    }
    Ok(())
}

/// The file's lines as zenoh reads them (split at the first `:`, trimmed, blank lines
/// skipped), checked to name each role once.
fn parse(text: &str) -> Result<BTreeMap<String, String>, String> {
    let mut passwords = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        let line_no = n + 1;
        if line.trim().is_empty() {
            continue;
        }
        let Some((user, password)) = line.split_once(':') else {
            return Err(format!("line {line_no}: expected `role:password`"));
        };
        let (user, password) = (user.trim(), password.trim());
        if !Role::ALL.iter().any(|r| r.user() == user) {
            return Err(format!(
                "line {line_no}: `{}` is not a role (coordinator, daemon, node)",
                user.escape_debug()
            ));
        }
        if password.is_empty() {
            return Err(format!("line {line_no}: the password of `{user}` is empty"));
        }
        if passwords
            .insert(user.to_owned(), password.to_owned())
            .is_some()
        {
            return Err(format!("line {line_no}: `{user}` is given twice"));
        }
    }
    let missing: Vec<&str> = Role::ALL
        .iter()
        .map(|r| r.user())
        .filter(|u| !passwords.contains_key(*u))
        .collect();
    if !missing.is_empty() {
        return Err(format!(
            "no password for {}: one `role:password` line for each of coordinator, daemon, node",
            missing.join(", ")
        ));
    }
    Ok(passwords)
}

/// The access-control rules of a daemon (zenoh `access_control`, JSON5). They judge what
/// arrives on each link by the role that link authenticated as; a link this daemon dialled
/// (to a machine listed before it) has no role and is judged by the default.
pub fn access_control() -> String {
    r#"{
  enabled: true,
  default_permission: "allow",
  rules: [
    { id: "commands", permission: "deny", flows: ["ingress"], messages: ["put", "delete"],
      key_exprs: ["dallebot-ctl/**"] },
    { id: "statuses", permission: "deny", flows: ["ingress"], messages: ["put", "delete"],
      key_exprs: ["dallebot-status/**"] },
    { id: "streams", permission: "deny", flows: ["ingress"], messages: ["put", "delete"],
      key_exprs: ["dallebot/**"] },
    { id: "tokens", permission: "deny", flows: ["ingress"], messages: ["liveliness_token"],
      key_exprs: ["dallebot-daemon/**", "dallebot-coordinator/**"] },
  ],
  subjects: [
    { id: "coordinator", usernames: ["coordinator"] },
    { id: "daemon", usernames: ["daemon"] },
    { id: "node", usernames: ["node"] },
    { id: "coordinator-cert", cert_common_names: ["dallebot-coordinator"] },
    { id: "daemon-cert", cert_common_names: ["dallebot-daemon"] },
    { id: "node-cert", cert_common_names: ["dallebot-node"] },
  ],
  policies: [
    { rules: ["commands"], subjects: ["daemon", "node", "daemon-cert", "node-cert"] },
    { rules: ["statuses"], subjects: ["coordinator", "daemon", "node",
      "coordinator-cert", "daemon-cert", "node-cert"] },
    { rules: ["streams"], subjects: ["coordinator", "coordinator-cert"] },
    { rules: ["tokens"], subjects: ["node", "node-cert"] },
  ],
}"#
    .to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rules_name_every_role_by_user_and_by_certificate() {
        let rules = access_control();
        for role in Role::ALL {
            assert!(rules.contains(&format!("usernames: [\"{}\"]", role.user())));
            assert!(rules.contains(&format!(
                "cert_common_names: [\"dallebot-{}\"]",
                role.user()
            )));
        }
    }

    #[test]
    fn a_tls_dir_names_the_file_it_lacks() {
        let dir = tempfile::tempdir().unwrap();
        for f in ["ca.pem", "daemon.pem", "daemon.key"] {
            std::fs::write(dir.path().join(f), "x").unwrap();
        }
        use std::os::unix::fs::PermissionsExt;
        let key = dir.path().join("daemon.key");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let daemon = role_tls(dir.path(), Role::Daemon).unwrap();
        assert_eq!(daemon.cert, dir.path().join("daemon.pem"));
        assert!(daemon.mutual);
        let e = role_tls(dir.path(), Role::Node).unwrap_err().to_string();
        assert!(
            e.contains("node.pem: no such file") && e.contains("dallebot-<role>"),
            "{e}"
        );
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = role_tls(dir.path(), Role::Daemon).unwrap_err().to_string();
        assert!(e.contains("chmod 600"), "{e}");
    }

    #[test]
    fn a_file_names_each_role_once_with_a_password() {
        let ok = parse("coordinator: c1\n\ndaemon:d2\nnode :n3\n").unwrap();
        assert_eq!(ok["coordinator"], "c1");
        assert_eq!(ok["node"], "n3");
        for (text, says) in [
            ("coordinator:c\ndaemon:d\n", "no password for node"),
            (
                "coordinator:c\ndaemon\nnode:n\n",
                "line 2: expected `role:password`",
            ),
            (
                "coordinator:c\ndaemon:d\nnode:n\nroot:x\n",
                "line 4: `root` is not a role",
            ),
            (
                "coordinator:c\ndaemon:\nnode:n\n",
                "line 2: the password of `daemon` is empty",
            ),
            ("node:a\nnode:b\n", "line 2: `node` is given twice"),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.contains(says), "{text:?}: {e}");
        }
    }

    #[test]
    fn a_file_others_can_read_is_refused_and_passwords_are_never_shown() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("auth");
        std::fs::write(
            &path,
            "coordinator:s3cret-c\ndaemon:s3cret-d\nnode:s3cret-n\n",
        )
        .unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = AuthFile::load(&path).err().unwrap().to_string();
        assert!(e.contains("chmod 600"), "{e}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        let file = AuthFile::load(&path).unwrap();
        let daemon = file.credentials(Role::Daemon);
        assert_eq!(daemon.dictionary.as_deref(), Some(path.as_path()));
        assert_eq!(file.credentials(Role::Node).dictionary, None);
        assert!(!format!("{daemon:?}").contains("s3cret"));
    }

    #[test]
    fn the_rules_parse_as_zenoh_access_control() {
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &access_control()).unwrap();
    }
}
