//! Opening zenoh sessions the way every ata process does, and the few
//! query helpers both sides use.
//!
//! Defaults keep a run private to the machine: the coordinator is a router
//! listening on loopback only, workers are clients that connect to it, and
//! neither scouts by multicast or gossips into a mesh. `--zenoh-config FILE`
//! replaces all of that with a plain zenoh json5 file, used as-is.

use std::path::PathBuf;
use std::time::Duration;

use zenoh::Session;

/// Bus options shared by `ata` and `ata-worker`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BusArgs {
    /// Endpoint to connect to, e.g. `tcp/10.0.0.5:7447` (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A zenoh json5 configuration file, used as-is (`--connect` and
    /// `--listen`, when given, still replace its endpoints).
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// User/password authentication: a file holding `user:password` (one
    /// line; keep it readable by you alone), sent to the router this
    /// process connects to. See deploy/README.md.
    #[arg(long = "credentials", value_name = "FILE")]
    pub credentials: Option<PathBuf>,
    /// Listen beyond this machine without TLS and a login (a coordinator
    /// refuses to otherwise): any host that reaches the port can then join
    /// as a worker, fetch the run's data and report results. Logged as a
    /// warning and in the run manifest.
    #[arg(long)]
    pub insecure: bool,
}

/// What a process is on the bus: it picks the default configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A router that workers connect to.
    Coordinator,
    /// A client that retries its connection until the coordinator is there.
    Worker,
    /// A client that gives up quickly (`ata status`).
    Probe,
    /// A router of its own (`ata router`): coordinator and workers connect
    /// to it from other machines and it routes between them.
    Router,
}

/// The coordinator's listen endpoint when none is given: loopback only, so
/// nothing off the machine can join unless the user opens it up.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Link lease: a frozen or unplugged peer is noticed within this time
/// (zenoh's default is 10 s). Keep-alives go at a quarter of it.
pub const LINK_LEASE_MS: u64 = 2500;

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("cannot read zenoh configuration {path}")]
    ConfigFile {
        path: PathBuf,
        #[source]
        source: zenoh::Error,
    },
    #[error("invalid zenoh configuration value {key} = {value}")]
    ConfigValue {
        key: &'static str,
        value: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("cannot read credentials from {path}: {reason}")]
    Credentials { path: PathBuf, reason: String },
    #[error("cannot open the zenoh session")]
    Open {
        #[source]
        source: zenoh::Error,
    },
    #[error(
        "refusing to listen on {} without TLS and a login: any host that reaches it could join the run, fetch its datasets and checkpoints and report results. Use the secure configuration (--zenoh-config deploy/secure/coordinator.json5 with a tls/ endpoint, see deploy/README.md), listen on loopback, or pass --insecure to accept the risk",
        endpoints.join(", ")
    )]
    Exposed { endpoints: Vec<String> },
    #[error("zenoh {what} on {key} failed")]
    Zenoh {
        what: &'static str,
        key: String,
        #[source]
        source: zenoh::Error,
    },
}

/// zenoh's bound on an assembled message.
const RX_LIMIT_KEY: &str = "transport/link/rx/max_message_size";

/// Twice the protocol's limit: what is between the two reaches the
/// handlers, which name it in the log as oversized and drop it.
pub const RX_LIMIT: usize = 2 * crate::protocol::MAX_MESSAGE_BYTES;

/// The zenoh configuration for `role` from `args`.
pub fn config(args: &BusArgs, role: Role) -> Result<zenoh::Config, BusError> {
    let mut config = match &args.zenoh_config {
        Some(path) => zenoh::Config::from_file(path).map_err(|source| BusError::ConfigFile {
            path: path.clone(),
            source,
        })?,
        None => default_config(role)?,
    };
    if !args.connect.is_empty() {
        set(&mut config, "connect/endpoints", json_list(&args.connect))?;
    }
    if !args.listen.is_empty() {
        set(&mut config, "listen/endpoints", json_list(&args.listen))?;
    }
    if matches!(role, Role::Coordinator | Role::Router) {
        let exposed = exposed_endpoints(&config);
        if !exposed.is_empty() {
            if !args.insecure {
                return Err(BusError::Exposed { endpoints: exposed });
            }
            tracing::warn!(endpoints = ?exposed, "--insecure: listening beyond this machine without TLS and a login; anyone who reaches these endpoints can join the run");
        }
    }
    // No peer makes this process assemble a message much past the
    // protocol's limit: zenoh drops it, fragment by fragment, before any
    // handler sees it. A config file may only lower the bound.
    let bound = config
        .get_json(RX_LIMIT_KEY)
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .map_or(RX_LIMIT, |theirs| theirs.min(RX_LIMIT));
    set(&mut config, RX_LIMIT_KEY, bound.to_string())?;
    if let Some(path) = &args.credentials {
        let (user, password) = read_credentials(path)?;
        set(
            &mut config,
            "transport/auth/usrpwd/user",
            json_string(&user),
        )?;
        set(
            &mut config,
            "transport/auth/usrpwd/password",
            json_string(&password),
        )?;
    }
    Ok(config)
}

/// Whether a listen endpoint stays on this machine: loopback addresses and
/// unix sockets.
fn is_local(endpoint: &str) -> bool {
    let Some((proto, rest)) = endpoint.split_once('/') else {
        return false;
    };
    if proto.starts_with("unixsock") {
        return true;
    }
    // `host:port`, `[v6]:port`, options after `#` or `?`.
    let addr = rest.split(['#', '?']).next().unwrap_or(rest);
    let host = match addr.rsplit_once(':') {
        Some((host, _port)) => host,
        None => addr,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// The listen endpoints of `config` that reach beyond this machine without
/// both TLS and a user/password login: what `--insecure` must accept.
pub fn exposed_endpoints(config: &zenoh::Config) -> Vec<String> {
    let listen: Vec<String> = config
        .get_json("listen/endpoints")
        .ok()
        .and_then(|json| serde_json::from_str::<serde_json::Value>(&json).ok())
        .map(|v| {
            // A list, or a list per mode.
            let lists: Vec<&serde_json::Value> = match &v {
                serde_json::Value::Object(by_mode) => by_mode.values().collect(),
                other => vec![other],
            };
            lists
                .iter()
                .filter_map(|l| l.as_array())
                .flatten()
                .filter_map(|e| e.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default();
    let login = config
        .get_json("transport/auth/usrpwd/dictionary_file")
        .ok()
        .is_some_and(|v| v.trim() != "null" && v.trim() != "\"\"");
    listen
        .into_iter()
        .filter(|e| !(is_local(e) || (e.starts_with("tls/") && login)))
        .collect()
}

/// `user:password` from the first line of `path`.
fn read_credentials(path: &std::path::Path) -> Result<(String, String), BusError> {
    let fail = |reason: String| BusError::Credentials {
        path: path.to_owned(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
    let line = text.lines().next().unwrap_or("").trim();
    match line.split_once(':') {
        Some((user, password)) if !user.is_empty() && !password.is_empty() => {
            Ok((user.to_owned(), password.to_owned()))
        }
        _ => Err(fail("expected one line `user:password`".into())),
    }
}

fn json_string(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| "\"\"".into())
}

fn default_config(role: Role) -> Result<zenoh::Config, BusError> {
    let mut config = zenoh::Config::default();
    set(&mut config, "scouting/multicast/enabled", "false".into())?;
    set(&mut config, "scouting/gossip/enabled", "false".into())?;
    set(
        &mut config,
        "transport/link/tx/lease",
        LINK_LEASE_MS.to_string(),
    )?;
    match role {
        Role::Coordinator | Role::Router => {
            set(&mut config, "mode", "\"router\"".into())?;
            set(
                &mut config,
                "listen/endpoints",
                json_list(&[DEFAULT_ENDPOINT]),
            )?;
        }
        Role::Worker | Role::Probe => {
            set(&mut config, "mode", "\"client\"".into())?;
            set(
                &mut config,
                "connect/endpoints",
                json_list(&[DEFAULT_ENDPOINT]),
            )?;
            if role == Role::Worker {
                // Wait for the coordinator forever, and come back after it
                // restarts: the session retries in the background.
                set(&mut config, "connect/timeout_ms", "-1".into())?;
                set(&mut config, "connect/exit_on_failure", "false".into())?;
            }
        }
    }
    Ok(config)
}

fn set(config: &mut zenoh::Config, key: &'static str, value: String) -> Result<(), BusError> {
    config
        .insert_json5(key, &value)
        .map_err(|source| BusError::ConfigValue { key, value, source })
}

fn json_list<S: AsRef<str>>(items: &[S]) -> String {
    let items: Vec<&str> = items.iter().map(AsRef::as_ref).collect();
    serde_json::to_string(&items).unwrap_or_else(|_| "[]".into())
}

/// Where `session` listens, as endpoint strings (`tcp/127.0.0.1:40123`).
pub async fn endpoints(session: &Session) -> Vec<String> {
    session
        .info()
        .locators()
        .await
        .iter()
        .map(ToString::to_string)
        .collect()
}

/// Opens a session.
pub async fn open(config: zenoh::Config) -> Result<Session, BusError> {
    zenoh::open(config)
        .await
        .map_err(|source| BusError::Open { source })
}

/// A queryable on `key` whose queries arrive on a channel
/// (`recv_async`), as the coordinator's loop takes them.
pub async fn queryable(
    session: &Session,
    key: &str,
) -> Result<
    zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    BusError,
> {
    session
        .declare_queryable(key)
        .await
        .map_err(|source| BusError::Zenoh {
            what: "queryable",
            key: key.to_owned(),
            source,
        })
}

/// Sends one query to `key` and returns the first reply's payload, or
/// `None` when nobody answered within `timeout` (the queryable is gone, or
/// not there yet): callers retry what must arrive.
pub async fn query(
    session: &Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
) -> Result<Option<Vec<u8>>, BusError> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .await
        .map_err(|source| BusError::Zenoh {
            what: "get",
            key: key.to_owned(),
            source,
        })?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            return Ok(Some(sample.payload().to_bytes().into_owned()));
        }
    }
    Ok(None)
}

/// Where this machine is, for logs and worker ids.
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|h| h.trim().to_owned())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "host".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_per_role_and_overrides() {
        for role in [Role::Coordinator, Role::Worker, Role::Probe, Role::Router] {
            config(&BusArgs::default(), role).unwrap();
        }
        let args = BusArgs {
            connect: vec!["tcp/10.0.0.1:7447".into()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..BusArgs::default()
        };
        let c = config(&args, Role::Coordinator).unwrap();
        let text = format!("{c}");
        assert!(
            text.contains("10.0.0.1:7447") && text.contains("127.0.0.1:0"),
            "{text}"
        );
        let bad = BusArgs {
            connect: vec!["not an endpoint".into()],
            ..BusArgs::default()
        };
        assert!(config(&bad, Role::Worker).is_err());
    }

    /// Every role bounds what zenoh assembles; a config file may lower the
    /// bound, not raise it.
    #[test]
    fn assembled_messages_are_bounded_and_a_file_only_lowers_the_bound() {
        let limit = |c: &zenoh::Config| c.get_json(RX_LIMIT_KEY).unwrap().parse::<usize>().unwrap();
        for role in [Role::Coordinator, Role::Worker, Role::Probe, Role::Router] {
            assert_eq!(limit(&config(&BusArgs::default(), role).unwrap()), RX_LIMIT);
        }
        let dir = tempfile::tempdir().unwrap();
        for (theirs, expected) in [(1 << 30, RX_LIMIT), (1 << 20, 1 << 20)] {
            let path = dir.path().join(format!("{theirs}.json5"));
            std::fs::write(
                &path,
                format!("{{ transport: {{ link: {{ rx: {{ max_message_size: {theirs} }} }} }} }}"),
            )
            .unwrap();
            let args = BusArgs {
                zenoh_config: Some(path),
                ..BusArgs::default()
            };
            assert_eq!(limit(&config(&args, Role::Worker).unwrap()), expected);
        }
    }

    #[test]
    fn credentials_come_from_a_file_and_bad_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("worker.credentials");
        std::fs::write(&good, "worker:s3cret\n").unwrap();
        let c = config(
            &BusArgs {
                credentials: Some(good),
                ..BusArgs::default()
            },
            Role::Worker,
        )
        .unwrap();
        let text = format!("{c}");
        assert!(text.contains("s3cret"), "{text}");
        let bad = dir.path().join("bad");
        std::fs::write(&bad, "no colon here\n").unwrap();
        for path in [bad, dir.path().join("missing")] {
            let err = config(
                &BusArgs {
                    credentials: Some(path.clone()),
                    ..BusArgs::default()
                },
                Role::Worker,
            )
            .unwrap_err();
            assert!(
                err.to_string().contains(&path.display().to_string()),
                "{err}"
            );
        }
    }

    #[test]
    fn listening_beyond_the_machine_needs_tls_and_a_login_or_insecure() {
        let coordinator = |listen: &[&str], insecure: bool| {
            config(
                &BusArgs {
                    listen: listen.iter().map(|s| s.to_string()).collect(),
                    insecure,
                    ..BusArgs::default()
                },
                Role::Coordinator,
            )
        };
        for local in [
            &["tcp/127.0.0.1:0"][..],
            &["tcp/localhost:7447"],
            &["tcp/[::1]:7447"],
            &["unixsock-stream//tmp/ata.sock"],
        ] {
            assert!(coordinator(local, false).is_ok(), "{local:?}");
        }
        let err = coordinator(&["tcp/127.0.0.1:0", "tcp/0.0.0.0:7447"], false).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("tcp/0.0.0.0:7447")
                && !text.contains("127.0.0.1")
                && text.contains("--insecure"),
            "{text}"
        );
        assert!(coordinator(&["tcp/10.0.0.5:7447"], false).is_err());
        // TLS without a login is still open to anyone with a certificate
        // of the CA; TLS with a login is what deploy/secure/ configures.
        assert!(coordinator(&["tls/0.0.0.0:7447"], false).is_err());
        let cfg = coordinator(&["tcp/0.0.0.0:7447"], true).unwrap();
        assert_eq!(exposed_endpoints(&cfg), ["tcp/0.0.0.0:7447"]);
        // The shipped secure configuration listens with TLS and a login.
        let secure = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/secure/coordinator.json5");
        let cfg = config(
            &BusArgs {
                zenoh_config: Some(secure),
                listen: vec!["tls/0.0.0.0:7447".into()],
                ..BusArgs::default()
            },
            Role::Coordinator,
        )
        .unwrap();
        assert!(exposed_endpoints(&cfg).is_empty());
        // `ata router` listens too: the same refusal and the same override.
        let router = |insecure: bool| {
            config(
                &BusArgs {
                    listen: vec!["tcp/0.0.0.0:7447".into()],
                    insecure,
                    ..BusArgs::default()
                },
                Role::Router,
            )
        };
        assert!(
            router(false)
                .unwrap_err()
                .to_string()
                .contains("--insecure")
        );
        assert!(router(true).is_ok());
        // Workers connect, they do not listen: nothing to refuse.
        assert!(
            config(
                &BusArgs {
                    listen: vec!["tcp/0.0.0.0:0".into()],
                    ..BusArgs::default()
                },
                Role::Worker
            )
            .is_ok()
        );
    }

    #[test]
    fn missing_config_file_names_it() {
        let args = BusArgs {
            zenoh_config: Some("/nonexistent/z.json5".into()),
            ..BusArgs::default()
        };
        let err = config(&args, Role::Worker).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/z.json5"), "{err}");
    }
}
