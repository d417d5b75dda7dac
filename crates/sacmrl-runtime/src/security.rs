//! Authentication and TLS of every sacmrl gRPC server and client, in one place.
//!
//! - **TLS**: tonic's rustls transport (ring provider). A server presents a PEM certificate
//!   chain and key ([`SecurityArgs::tls_cert`], [`SecurityArgs::tls_key`]); a client verifies
//!   it against a CA certificate ([`SecurityArgs::tls_ca`]) and the server name (the host of
//!   the address, or [`SecurityArgs::tls_domain`]).
//! - **Bearer tokens**: every request but the health check carries `authorization: Bearer
//!   <token>`. A server knows a *worker* token and an *admin* token (files or environment
//!   variables, never command-line values) and keeps only their SHA-256 digests; a presented
//!   token is hashed and compared with both digests in constant time ([`subtle`]), so the
//!   comparison takes the same time whatever the token and whichever role matches.
//! - **Roles per RPC**: [`METHOD_ACCESS`] is the one table that names, for every full gRPC
//!   method path, who may call it. A path that is not in the table needs the admin token, and a
//!   test enumerates the RPCs of `proto/sacmrl/v1/sacmrl.proto` so that a new RPC without an
//!   entry fails it. Missing or unknown token: `UNAUTHENTICATED`; a worker token on an admin
//!   RPC: `PERMISSION_DENIED`. The check is a tower layer in front of every service of the
//!   server ([`ServerSecurity::server`]), so it runs before any request body is decoded.
//! - **Health stays open** (`grpc.health.v1.Health/*`): probes (Kubernetes, compose, a
//!   supervisor waiting for readiness) carry no credentials, and health reveals nothing but
//!   SERVING / NOT_SERVING. Reflection needs a worker token: it describes the API to whoever
//!   may call it.
//! - **Plaintext** without tokens only when asked for (`--insecure`, `SACMRL_INSECURE=1`) and
//!   only when the server listens on, or the client talks to, a loopback address; otherwise
//!   the process refuses to start with a message that says so.
//! - **Worker identities** (optional, `--worker-identities-file`): further worker tokens, each
//!   bound to a name. A worker presenting the token of identity `alice` may use only the worker
//!   ids `alice` and `alice/...` in Lease, Report, Abandon, pushes and heartbeats, and the
//!   shared worker token may use none of them, so leases taken under an identity are out of
//!   reach of every other token, whatever worker id it claims ([`check_worker_claim`];
//!   PERMISSION_DENIED). Without identities a worker id is what a worker-token holder says it
//!   is (ownership then guards against accidents and guessed task ids, not against a holder
//!   of the shared token who knows another's id).
//! - [`generate_secrets`] makes what a cluster needs (a self-signed CA, a server certificate it
//!   signed for the given names, a worker token and an admin token) as files of mode 0600 in a
//!   directory of mode 0700: `sacmrl train` does it per run, `sacmrl secrets generate` for
//!   docker compose and Kubernetes.

use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context as TaskContext, Poll};

use anyhow::{Context as _, bail};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;
use tonic::Status;
use tonic::metadata::{Ascii, MetadataValue};

/// Who may call an RPC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Anyone, without a token (health checks only).
    Open,
    /// A worker token or an admin token.
    Worker,
    /// The admin token only.
    Admin,
}

/// The role a valid token grants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    Worker,
    Admin,
}

impl Role {
    /// Whether this role may call an RPC of `access`.
    pub fn may(self, access: Access) -> bool {
        match access {
            Access::Open | Access::Worker => true,
            Access::Admin => self == Role::Admin,
        }
    }
}

/// Every RPC any sacmrl server serves, by full gRPC method path, and who may call it. The one
/// table of roles: a path not listed needs the admin token ([`access_of`]).
///
/// `Scheduler/GetRunConfig` is a worker RPC: every rollout worker and external simulator reads
/// its environment and worker settings from it at start.
pub const METHOD_ACCESS: &[(&str, Access)] = &[
    ("/sacmrl.v1.Scheduler/Lease", Access::Worker),
    ("/sacmrl.v1.Scheduler/Report", Access::Worker),
    ("/sacmrl.v1.Scheduler/Abandon", Access::Worker),
    ("/sacmrl.v1.Scheduler/GetState", Access::Worker),
    ("/sacmrl.v1.Scheduler/CheckTask", Access::Worker),
    ("/sacmrl.v1.Scheduler/GetRunConfig", Access::Worker),
    ("/sacmrl.v1.Learner/PushTrajectories", Access::Worker),
    ("/sacmrl.v1.Learner/WatchPolicy", Access::Worker),
    ("/sacmrl.v1.Learner/GetPolicy", Access::Worker),
    ("/sacmrl.v1.Learner/Act", Access::Worker),
    ("/sacmrl.v1.Learner/GetStatus", Access::Worker),
    ("/sacmrl.v1.Learner/Heartbeat", Access::Worker),
    ("/sacmrl.v1.Control/Scale", Access::Admin),
    ("/sacmrl.v1.Control/GetCluster", Access::Admin),
    ("/grpc.health.v1.Health/Check", Access::Open),
    ("/grpc.health.v1.Health/Watch", Access::Open),
    (
        "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
        Access::Worker,
    ),
];

/// Who may call the RPC at `path` (a full method path such as `/sacmrl.v1.Scheduler/Lease`);
/// a path the table does not name needs the admin token.
pub fn access_of(path: &str) -> Access {
    METHOD_ACCESS
        .iter()
        .find(|(p, _)| *p == path)
        .map(|(_, a)| *a)
        .unwrap_or(Access::Admin)
}

/// The environment variable with the bearer token a client presents (instead of a file).
pub const ENV_TOKEN: &str = "SACMRL_TOKEN";
/// The environment variable with the worker token a server accepts (instead of a file).
pub const ENV_WORKER_TOKEN: &str = "SACMRL_WORKER_TOKEN";
/// The environment variable with the admin token a server accepts (instead of a file).
pub const ENV_ADMIN_TOKEN: &str = "SACMRL_ADMIN_TOKEN";

/// The file names [`generate_secrets`] writes.
pub const CA_CERT_FILE: &str = "ca.pem";
pub const SERVER_CERT_FILE: &str = "server.pem";
pub const SERVER_KEY_FILE: &str = "server.key";
pub const WORKER_TOKEN_FILE: &str = "worker.token";
pub const ADMIN_TOKEN_FILE: &str = "admin.token";
/// The identities file `sacmrl secrets generate --worker-identity NAME` writes (the servers'
/// `--worker-identities-file`), beside one `worker-NAME.token` per identity.
pub const WORKER_IDENTITIES_FILE: &str = "worker-identities";

/// The longest identity name; names are ASCII letters, digits, `.`, `_` and `-`.
pub const MAX_IDENTITY_BYTES: usize = 64;

/// The file of the token of worker identity `name` ([`WORKER_IDENTITIES_FILE`]).
pub fn identity_token_file(name: &str) -> String {
    format!("worker-{name}.token")
}

/// Worker identity names: each 1 to [`MAX_IDENTITY_BYTES`] ASCII letters, digits, `.`, `_`
/// or `-` (so no `/`: `NAME/...` is the identity's own id space), none given twice.
pub fn check_identity_names<'a>(names: impl IntoIterator<Item = &'a str>) -> anyhow::Result<()> {
    let mut seen = std::collections::HashSet::new();
    for name in names {
        let valid = !name.is_empty()
            && name.len() <= MAX_IDENTITY_BYTES
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b));
        if !valid {
            bail!(
                "worker identity `{}`: 1 to {MAX_IDENTITY_BYTES} ASCII letters, digits, `.`, `_` \
                 or `-`",
                sacmrl_proto::limits::for_log(name)
            );
        }
        if !seen.insert(name) {
            bail!("worker identity `{name}` is named twice");
        }
    }
    Ok(())
}

/// The names a generated server certificate is valid for by default: loopback, and the
/// service names of docker compose and the Kubernetes manifests.
pub const DEFAULT_SERVER_NAMES: &[&str] = &[
    "localhost",
    "127.0.0.1",
    "::1",
    "scheduler",
    "learner",
    "sacmrl-scheduler",
    "sacmrl-learner",
    "sacmrl-scheduler.sacmrl.svc",
    "sacmrl-learner.sacmrl.svc",
    "sacmrl-scheduler.sacmrl.svc.cluster.local",
    "sacmrl-learner.sacmrl.svc.cluster.local",
];

/// The TLS and token flags every sacmrl process takes (servers and clients). Values come from
/// flags or the environment variables named; tokens themselves only from files or
/// `SACMRL_TOKEN` / `SACMRL_WORKER_TOKEN` / `SACMRL_ADMIN_TOKEN`, never from the command line.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SecurityArgs {
    /// PEM certificate chain a server presents (with --tls-key).
    #[arg(long, env = "SACMRL_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "SACMRL_TLS_KEY")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA certificate a client verifies servers against.
    #[arg(long, env = "SACMRL_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// The server name a client checks in the server's certificate (default: the host of the
    /// address it connects to).
    #[arg(long, env = "SACMRL_TLS_DOMAIN")]
    pub tls_domain: Option<String>,
    /// File with the bearer token this process presents as a client (or SACMRL_TOKEN; a server
    /// that also calls other servers falls back to its worker token).
    #[arg(long, env = "SACMRL_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// File with the worker token a server accepts (or SACMRL_WORKER_TOKEN).
    #[arg(long, env = "SACMRL_WORKER_TOKEN_FILE")]
    pub worker_token_file: Option<PathBuf>,
    /// File with the admin token a server accepts (or SACMRL_ADMIN_TOKEN).
    #[arg(long, env = "SACMRL_ADMIN_TOKEN_FILE")]
    pub admin_token_file: Option<PathBuf>,
    /// File of further worker tokens a server accepts, each bound to an identity: lines
    /// `NAME TOKEN` (`#` comments). The token of `NAME` may use only the worker ids `NAME` and
    /// `NAME/...`, and no other token may use those (`sacmrl secrets generate
    /// --worker-identity NAME` writes it).
    #[arg(long, env = "SACMRL_WORKER_IDENTITIES_FILE")]
    pub worker_identities_file: Option<PathBuf>,
    /// Plaintext without tokens. Only for loopback addresses; refused otherwise.
    #[arg(long, env = "SACMRL_INSECURE")]
    pub insecure: bool,
}

impl SecurityArgs {
    /// The arguments of a process started with the secrets of `dir` ([`generate_secrets`]):
    /// server certificate and key, CA, both server tokens, and `client_token` as its own.
    pub fn from_dir(dir: &Path, client_token: Role) -> Self {
        Self {
            tls_cert: Some(dir.join(SERVER_CERT_FILE)),
            tls_key: Some(dir.join(SERVER_KEY_FILE)),
            tls_ca: Some(dir.join(CA_CERT_FILE)),
            tls_domain: None,
            token_file: Some(dir.join(match client_token {
                Role::Worker => WORKER_TOKEN_FILE,
                Role::Admin => ADMIN_TOKEN_FILE,
            })),
            worker_token_file: Some(dir.join(WORKER_TOKEN_FILE)),
            admin_token_file: Some(dir.join(ADMIN_TOKEN_FILE)),
            worker_identities_file: None,
            insecure: false,
        }
    }

    /// Every environment variable these settings are read from (to remove from a child's
    /// environment before [`SecurityArgs::to_env`], so nothing leaks in from the parent's).
    pub const ENV: &[&str] = &[
        "SACMRL_TLS_CERT",
        "SACMRL_TLS_KEY",
        "SACMRL_TLS_CA",
        "SACMRL_TLS_DOMAIN",
        "SACMRL_TOKEN_FILE",
        "SACMRL_WORKER_TOKEN_FILE",
        "SACMRL_ADMIN_TOKEN_FILE",
        "SACMRL_WORKER_IDENTITIES_FILE",
        "SACMRL_INSECURE",
        ENV_TOKEN,
        ENV_WORKER_TOKEN,
        ENV_ADMIN_TOKEN,
    ];

    /// The environment variables that give a child process these settings (paths only, never
    /// token values), for `Command::envs`; unset settings are left out (clap refuses an empty
    /// path), so remove [`SecurityArgs::ENV`] first.
    pub fn to_env(&self) -> Vec<(&'static str, String)> {
        let p = |p: &Option<PathBuf>| p.as_ref().map(|p| p.display().to_string());
        vec![
            ("SACMRL_TLS_CERT", p(&self.tls_cert)),
            ("SACMRL_TLS_KEY", p(&self.tls_key)),
            ("SACMRL_TLS_CA", p(&self.tls_ca)),
            ("SACMRL_TLS_DOMAIN", self.tls_domain.clone()),
            ("SACMRL_TOKEN_FILE", p(&self.token_file)),
            ("SACMRL_WORKER_TOKEN_FILE", p(&self.worker_token_file)),
            ("SACMRL_ADMIN_TOKEN_FILE", p(&self.admin_token_file)),
            (
                "SACMRL_WORKER_IDENTITIES_FILE",
                p(&self.worker_identities_file),
            ),
            ("SACMRL_INSECURE", Some(self.insecure.to_string())),
        ]
        .into_iter()
        .filter_map(|(k, v)| Some((k, v.filter(|v| !v.is_empty())?)))
        .collect()
    }

    /// Environment variables that would override a child's files with values of the parent
    /// (to remove with `Command::env_remove`).
    pub const VALUE_ENV: &[&str] = &[ENV_TOKEN, ENV_WORKER_TOKEN, ENV_ADMIN_TOKEN];

    /// The security of a server listening on `listen`.
    pub fn server(&self, role: &str, listen: &str) -> anyhow::Result<ServerSecurity> {
        if self.insecure {
            ensure_loopback(listen, role)?;
            tracing::warn!(
                %listen,
                "{role}: --insecure: plaintext gRPC without tokens (loopback only)"
            );
            return Ok(ServerSecurity {
                tls: None,
                tokens: None,
            });
        }
        let (Some(cert), Some(key)) = (non_empty(&self.tls_cert), non_empty(&self.tls_key)) else {
            bail!(
                "the {role} serves gRPC over TLS with bearer tokens: give --tls-cert and \
                 --tls-key (or SACMRL_TLS_CERT, SACMRL_TLS_KEY) and the tokens \
                 (--worker-token-file, --admin-token-file or SACMRL_WORKER_TOKEN, \
                 SACMRL_ADMIN_TOKEN); `sacmrl secrets generate --out DIR` makes them; plaintext \
                 without tokens only with --insecure on a loopback address"
            )
        };
        let cert_pem = read(cert, "TLS certificate")?;
        let key_pem = read(key, "TLS key")?;
        let worker = load_token(
            non_empty(&self.worker_token_file),
            ENV_WORKER_TOKEN,
            "worker",
        )?
        .with_context(|| {
            format!(
                "the {role} needs the worker token it accepts: --worker-token-file FILE or \
                 SACMRL_WORKER_TOKEN"
            )
        })?;
        let admin = load_token(non_empty(&self.admin_token_file), ENV_ADMIN_TOKEN, "admin")?
            .with_context(|| {
                format!(
                    "the {role} needs the admin token it accepts: --admin-token-file FILE or \
                     SACMRL_ADMIN_TOKEN"
                )
            })?;
        if bool::from(digest(&worker).as_slice().ct_eq(digest(&admin).as_slice())) {
            bail!("the worker token and the admin token are the same; they must differ");
        }
        let identities = match non_empty(&self.worker_identities_file) {
            Some(f) => read_identities(f)?,
            None => Vec::new(),
        };
        let tokens = Tokens::new(&worker, &admin).with_identities(&identities)?;
        if !identities.is_empty() {
            tracing::info!(
                identities = identities.len(),
                "{role}: worker identities: each named token keeps its own worker ids"
            );
        }
        Ok(ServerSecurity {
            tls: Some(
                tonic::transport::ServerTlsConfig::new()
                    .identity(tonic::transport::Identity::from_pem(cert_pem, key_pem)),
            ),
            tokens: Some(Arc::new(tokens)),
        })
    }

    /// The security of a client that talks to `targets` (addresses "host:port" or URIs).
    pub fn client(&self, targets: &[&str]) -> anyhow::Result<ClientSecurity> {
        if self.insecure {
            for t in targets {
                ensure_loopback(t, "client")?;
            }
            return Ok(ClientSecurity::default());
        }
        let Some(ca) = non_empty(&self.tls_ca) else {
            bail!(
                "gRPC clients verify the server's TLS certificate: give --tls-ca FILE (or \
                 SACMRL_TLS_CA), the CA certificate of the cluster; plaintext without tokens \
                 only with --insecure against a loopback address"
            )
        };
        let ca_pem = read(ca, "TLS CA certificate")?;
        let token = match load_token(non_empty(&self.token_file), ENV_TOKEN, "client")? {
            Some(t) => t,
            None => load_token(
                non_empty(&self.worker_token_file),
                ENV_WORKER_TOKEN,
                "worker",
            )?
            .context(
                "gRPC calls carry a bearer token: give --token-file FILE (or SACMRL_TOKEN_FILE, \
                 or the token itself in SACMRL_TOKEN)",
            )?,
        };
        ClientSecurity::new(Some(ca_pem), self.tls_domain.clone(), Some(token.as_str()))
    }
}

fn non_empty(p: &Option<PathBuf>) -> Option<&Path> {
    p.as_deref().filter(|p| !p.as_os_str().is_empty())
}

fn read(path: &Path, what: &str) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("reading the {what} {}", path.display()))
}

/// A token from `file`, else from the environment variable `env`; `None` when neither is set.
fn load_token(file: Option<&Path>, env: &str, what: &str) -> anyhow::Result<Option<String>> {
    let raw = match file {
        Some(f) => std::fs::read_to_string(f)
            .with_context(|| format!("reading the {what} token file {}", f.display()))?,
        None => match std::env::var(env) {
            Ok(v) if !v.is_empty() => v,
            _ => return Ok(None),
        },
    };
    let token = raw.trim().to_string();
    check_token(&token, what)?;
    Ok(Some(token))
}

/// A token a server accepts: at least 16 characters, printable ASCII.
fn check_token(token: &str, what: &str) -> anyhow::Result<()> {
    if token.len() < 16 {
        bail!("the {what} token is shorter than 16 characters");
    }
    if !token.bytes().all(|b| b.is_ascii_graphic()) {
        bail!("the {what} token has characters other than printable ASCII");
    }
    Ok(())
}

/// The `NAME TOKEN` lines of a worker identities file.
fn read_identities(file: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("reading the worker identities file {}", file.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(name), Some(token), None) = (parts.next(), parts.next(), parts.next()) else {
            bail!("{} line {}: expected `NAME TOKEN`", file.display(), i + 1);
        };
        out.push((name.to_string(), token.to_string()));
    }
    Ok(out)
}

/// The host part of an address ("host:port", "\[::1\]:port" or a URI).
pub fn host_of(addr: &str) -> String {
    let rest = addr.split_once("://").map_or(addr, |(_, r)| r);
    let authority = rest.split('/').next().unwrap_or(rest);
    if let Some(v6) = authority.strip_prefix('[') {
        return v6.split(']').next().unwrap_or(v6).to_string();
    }
    match authority.rsplit_once(':') {
        Some((h, _)) => h.to_string(),
        None => authority.to_string(),
    }
}

/// Whether `addr`'s host is a loopback address (or `localhost`).
pub fn is_loopback(addr: &str) -> bool {
    let host = host_of(addr);
    host.eq_ignore_ascii_case("localhost")
        || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

fn ensure_loopback(addr: &str, who: &str) -> anyhow::Result<()> {
    if !is_loopback(addr) {
        bail!(
            "{who}: --insecure (plaintext gRPC without tokens) is only allowed on loopback \
             addresses (127.0.0.1, ::1, localhost), not `{addr}`; use TLS and tokens \
             (`sacmrl secrets generate --out DIR`)"
        );
    }
    Ok(())
}

fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

/// The digests of the tokens a server accepts.
#[derive(Clone)]
pub struct Tokens {
    worker: [u8; 32],
    admin: [u8; 32],
    /// Worker tokens bound to identities: (name, digest); shared with every [`Caller`].
    named: Identities,
}

/// Worker identities: (name, token digest).
type Identities = Arc<[(Arc<str>, [u8; 32])]>;

/// Who made a request, as the auth layer found it; in the request's extensions for the
/// services ([`check_worker_claim`]).
#[derive(Debug, Clone)]
pub struct Caller {
    pub role: Role,
    /// The identity of a named worker token; `None` for the shared worker token and admin.
    pub identity: Option<Arc<str>>,
    /// Every identity of the server, whose ids only their own tokens may use.
    identities: Identities,
}

impl Caller {
    /// The caller the auth layer found for `request` (`None` on an `--insecure` server).
    pub fn of<T>(request: &tonic::Request<T>) -> Option<Self> {
        request.extensions().get::<Self>().cloned()
    }
}

fn claims(id: &str, name: &str) -> bool {
    id.strip_prefix(name)
        .is_some_and(|rest| rest.is_empty() || rest.starts_with('/'))
}

/// Whether the caller may act as `worker_id` (Lease, Report, Abandon, a push, a heartbeat):
/// the token of identity `n` only as `n` or `n/...`, the shared worker token as anything but
/// those of an identity; admin and an unauthenticated server (`--insecure`) as anyone.
pub fn check_worker_claim(caller: Option<&Caller>, worker_id: &str) -> Result<(), Status> {
    let Some(caller) = caller else { return Ok(()) };
    if caller.role == Role::Admin {
        return Ok(());
    }
    match &caller.identity {
        Some(name) if !claims(worker_id, name) => Err(Status::permission_denied(format!(
            "the token of worker identity `{name}` may use only the worker ids `{name}` and \
             `{name}/...`"
        ))),
        Some(_) => Ok(()),
        None => match caller.identities.iter().find(|(r, _)| claims(worker_id, r)) {
            Some((r, _)) => Err(Status::permission_denied(format!(
                "worker ids `{r}` and `{r}/...` belong to a worker identity: only its token \
                 may use them"
            ))),
            None => Ok(()),
        },
    }
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Tokens(..)")
    }
}

impl Tokens {
    pub fn new(worker: &str, admin: &str) -> Self {
        Self {
            worker: digest(worker),
            admin: digest(admin),
            named: Arc::from(Vec::new()),
        }
    }

    /// These tokens and the worker identities `(name, token)`: names valid and distinct
    /// ([`check_identity_names`]), every token valid and different from all others.
    pub fn with_identities(mut self, identities: &[(String, String)]) -> anyhow::Result<Self> {
        check_identity_names(identities.iter().map(|(n, _)| n.as_str()))?;
        let mut digests = vec![self.worker, self.admin];
        let mut named = Vec::with_capacity(identities.len());
        for (name, token) in identities {
            check_token(token, &format!("worker identity `{name}`'s"))?;
            let d = digest(token);
            if digests.contains(&d) {
                bail!("the token of worker identity `{name}` is another token's too");
            }
            digests.push(d);
            named.push((Arc::from(name.as_str()), d));
        }
        self.named = named.into();
        Ok(self)
    }

    /// The role `token` grants, or `None`. Every digest is compared, in constant time.
    pub fn role_of(&self, token: &str) -> Option<Role> {
        self.identify(token).map(|c| c.role)
    }

    /// The caller `token` makes, or `None`. Every digest (shared, admin, each identity's) is
    /// compared, in constant time, whichever matches.
    pub fn identify(&self, token: &str) -> Option<Caller> {
        let d = digest(token);
        let is_worker = bool::from(d.as_slice().ct_eq(self.worker.as_slice()));
        let is_admin = bool::from(d.as_slice().ct_eq(self.admin.as_slice()));
        let mut named = None;
        for (name, nd) in self.named.iter() {
            if bool::from(d.as_slice().ct_eq(nd.as_slice())) {
                named = Some(name.clone());
            }
        }
        let caller = |role, identity| Caller {
            role,
            identity,
            identities: self.named.clone(),
        };
        match (is_admin, is_worker, named) {
            (true, _, _) => Some(caller(Role::Admin, None)),
            (false, true, _) => Some(caller(Role::Worker, None)),
            (false, false, Some(name)) => Some(caller(Role::Worker, Some(name))),
            (false, false, None) => None,
        }
    }

    /// Whether a request to `path` with these `authorization` header bytes may go on; the
    /// caller when the path needs a token.
    pub fn check(
        &self,
        path: &str,
        authorization: Option<&[u8]>,
    ) -> Result<Option<Caller>, Status> {
        let access = access_of(path);
        if access == Access::Open {
            return Ok(None);
        }
        let token = authorization
            .and_then(|h| std::str::from_utf8(h).ok())
            .and_then(|h| {
                let (scheme, token) = h.split_once(' ')?;
                scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
            })
            .ok_or_else(|| {
                Status::unauthenticated("missing bearer token (authorization: Bearer <token>)")
            })?;
        match self.identify(token) {
            None => Err(Status::unauthenticated("invalid bearer token")),
            Some(caller) if caller.role.may(access) => Ok(Some(caller)),
            Some(_) => Err(Status::permission_denied(format!(
                "{path} needs the admin token"
            ))),
        }
    }
}

/// A server's TLS identity and accepted tokens (`None`, `None`: `--insecure` on loopback).
#[derive(Debug, Clone)]
pub struct ServerSecurity {
    tls: Option<tonic::transport::ServerTlsConfig>,
    tokens: Option<Arc<Tokens>>,
}

/// The tonic server type every sacmrl server is built as.
pub type SecureServer =
    tonic::transport::Server<tower::layer::util::Stack<AuthLayer, tower::layer::util::Identity>>;

impl ServerSecurity {
    /// A tonic server builder with the TLS identity and the token check in front of every
    /// service added to it, and the HTTP/2 limits of `sacmrl_proto::limits` (streams per
    /// connection, header list size, pending resets, keep-alive).
    pub fn server(&self) -> anyhow::Result<SecureServer> {
        use sacmrl_proto::limits;
        let builder = tonic::transport::Server::builder()
            .max_concurrent_streams(limits::MAX_STREAMS_PER_CONNECTION)
            .http2_max_header_list_size(limits::MAX_HEADER_LIST_BYTES)
            .http2_max_pending_accept_reset_streams(Some(limits::MAX_PENDING_RESET_STREAMS))
            .http2_keepalive_interval(Some(std::time::Duration::from_secs(
                limits::HTTP2_KEEPALIVE_INTERVAL_S,
            )))
            .http2_keepalive_timeout(Some(std::time::Duration::from_secs(
                limits::HTTP2_KEEPALIVE_TIMEOUT_S,
            )));
        let builder = match &self.tls {
            Some(tls) => builder
                .tls_config(tls.clone())
                .context("the server's TLS certificate and key")?,
            None => builder,
        };
        Ok(builder.layer(AuthLayer {
            tokens: self.tokens.clone(),
        }))
    }

    /// Whether TLS is on.
    pub fn is_tls(&self) -> bool {
        self.tls.is_some()
    }
}

/// The tower layer that checks every request's bearer token against [`METHOD_ACCESS`].
#[derive(Debug, Clone)]
pub struct AuthLayer {
    tokens: Option<Arc<Tokens>>,
}

impl<S> tower::Layer<S> for AuthLayer {
    type Service = AuthService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        AuthService {
            inner,
            tokens: self.tokens.clone(),
        }
    }
}

/// [`AuthLayer`]'s service.
#[derive(Debug, Clone)]
pub struct AuthService<S> {
    inner: S,
    tokens: Option<Arc<Tokens>>,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send + 'static>>;

impl<S, ReqBody, ResBody> tower::Service<http::Request<ReqBody>> for AuthService<S>
where
    S: tower::Service<http::Request<ReqBody>, Response = http::Response<ResBody>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    ReqBody: Send + 'static,
    ResBody: Default + Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<Result<S::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut TaskContext<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: http::Request<ReqBody>) -> Self::Future {
        if let Some(tokens) = &self.tokens {
            let auth = req
                .headers()
                .get(http::header::AUTHORIZATION)
                .map(|v| v.as_bytes());
            match tokens.check(req.uri().path(), auth) {
                Err(status) => {
                    return Box::pin(async move { Ok(status.into_http::<ResBody>()) });
                }
                Ok(Some(caller)) => {
                    req.extensions_mut().insert(caller);
                }
                Ok(None) => {}
            }
        }
        // The service that was polled ready serves this call; a fresh clone takes its place.
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(inner.call(req))
    }
}

/// What a client needs: the CA and server name to verify, the token to present.
#[derive(Debug, Clone, Default)]
pub struct ClientSecurity {
    ca_pem: Option<Vec<u8>>,
    domain: Option<String>,
    token: Option<MetadataValue<Ascii>>,
}

impl ClientSecurity {
    /// A client that verifies servers against `ca_pem` (plaintext when `None`) and presents
    /// `token` (none when `None`).
    pub fn new(
        ca_pem: Option<Vec<u8>>,
        domain: Option<String>,
        token: Option<&str>,
    ) -> anyhow::Result<Self> {
        let token = token
            .map(|t| {
                MetadataValue::try_from(format!("Bearer {t}"))
                    .map(|mut v| {
                        v.set_sensitive(true);
                        v
                    })
                    .context("the token is not a valid header value")
            })
            .transpose()?;
        Ok(Self {
            ca_pem,
            domain: domain.filter(|d| !d.is_empty()),
            token,
        })
    }

    /// Plaintext, no token (the `--insecure` client).
    pub fn insecure() -> Self {
        Self::default()
    }

    /// The same with another token.
    pub fn with_token(&self, token: &str) -> anyhow::Result<Self> {
        Self::new(self.ca_pem.clone(), self.domain.clone(), Some(token))
    }

    /// The same without a token (tests of refusals).
    pub fn without_token(&self) -> Self {
        Self {
            token: None,
            ..self.clone()
        }
    }

    /// Whether TLS is on.
    pub fn is_tls(&self) -> bool {
        self.ca_pem.is_some()
    }

    /// The endpoint of `addr` with TLS when on (`https://`).
    pub fn endpoint(&self, addr: &str) -> anyhow::Result<tonic::transport::Endpoint> {
        let mut uri = sacmrl_proto::net::endpoint_uri(addr);
        if self.ca_pem.is_some()
            && let Some(rest) = uri.strip_prefix("http://")
        {
            uri = format!("https://{rest}");
        }
        let endpoint = tonic::transport::Endpoint::from_shared(uri)
            .with_context(|| format!("bad address `{addr}`"))?;
        Ok(match &self.ca_pem {
            Some(ca) => {
                let mut tls = tonic::transport::ClientTlsConfig::new()
                    .ca_certificate(tonic::transport::Certificate::from_pem(ca));
                if let Some(d) = &self.domain {
                    tls = tls.domain_name(d.clone());
                }
                endpoint
                    .tls_config(tls)
                    .with_context(|| format!("TLS settings for `{addr}`"))?
            }
            None => endpoint,
        })
    }

    /// The interceptor that adds the bearer token to every request.
    pub fn interceptor(&self) -> BearerToken {
        BearerToken(self.token.clone())
    }
}

/// Adds `authorization: Bearer <token>` to every request (nothing when there is no token).
#[derive(Debug, Clone)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, Status> {
        if let Some(t) = &self.0 {
            req.metadata_mut().insert("authorization", t.clone());
        }
        Ok(req)
    }
}

/// Files of [`generate_secrets`].
#[derive(Debug, Clone)]
pub struct SecretFiles {
    pub dir: PathBuf,
}

impl SecretFiles {
    pub fn ca_cert(&self) -> PathBuf {
        self.dir.join(CA_CERT_FILE)
    }
    pub fn worker_token(&self) -> PathBuf {
        self.dir.join(WORKER_TOKEN_FILE)
    }
    pub fn admin_token(&self) -> PathBuf {
        self.dir.join(ADMIN_TOKEN_FILE)
    }
}

/// Writes a token per worker identity in `names` (`worker-NAME.token`, what that worker
/// presents) and the servers' [`WORKER_IDENTITIES_FILE`] with all of them, into `dir` (mode
/// 0600); the file names written.
pub fn generate_identities(dir: &Path, names: &[String]) -> anyhow::Result<Vec<String>> {
    let mut lines = String::from(
        "# Worker identities: NAME TOKEN. The token of NAME may use only the worker ids NAME and\n\
         # NAME/...; no other token may use them. For the servers' --worker-identities-file.\n",
    );
    check_identity_names(names.iter().map(String::as_str))?;
    let mut files = Vec::new();
    for name in names {
        let token = new_token()?;
        let file = identity_token_file(name);
        write_private(&dir.join(&file), token.as_bytes())?;
        lines.push_str(&format!("{name} {token}\n"));
        files.push(file);
    }
    write_private(&dir.join(WORKER_IDENTITIES_FILE), lines.as_bytes())?;
    files.push(WORKER_IDENTITIES_FILE.to_string());
    Ok(files)
}

/// A fresh random token: 32 bytes from the operating system's generator, as 64 hex digits.
pub fn new_token() -> anyhow::Result<String> {
    let mut bytes = [0u8; 32];
    os_random(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn os_random(bytes: &mut [u8]) -> anyhow::Result<()> {
    use std::io::Read as _;
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(bytes))
        .context("reading /dev/urandom")
}

/// Writes `bytes` to `path` with mode 0600, atomically (the file never exists with wider
/// permissions).
pub fn write_private(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    crate::write_atomic_private(path, bytes)
}

/// Sets a file's or directory's permission bits.
pub fn set_mode(path: &Path, mode: u32) -> anyhow::Result<()> {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("setting the mode of {}", path.display()))
}

/// Generates a cluster's secrets into `dir` (created with mode 0700): a self-signed CA
/// (`ca.pem`; its key is not kept), a server certificate and key it signed for `server_names`
/// (`server.pem`, `server.key`), a worker token and an admin token (`worker.token`,
/// `admin.token`). Every file has mode 0600.
pub fn generate_secrets(dir: &Path, server_names: &[String]) -> anyhow::Result<SecretFiles> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    set_mode(dir, 0o700)?;
    let ca_key = rcgen::KeyPair::generate().context("generating the CA key")?;
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new())?;
    ca_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "sacmrl cluster CA");
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::CrlSign,
        rcgen::KeyUsagePurpose::DigitalSignature,
    ];
    let ca_cert = ca_params.self_signed(&ca_key).context("signing the CA")?;
    let issuer = rcgen::Issuer::new(ca_params, ca_key);
    let server_key = rcgen::KeyPair::generate().context("generating the server key")?;
    let mut params = rcgen::CertificateParams::new(server_names.to_vec())
        .context("the server certificate's names")?;
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "sacmrl server");
    params.is_ca = rcgen::IsCa::ExplicitNoCa;
    params.key_usages = vec![rcgen::KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth];
    let server_cert = params
        .signed_by(&server_key, &issuer)
        .context("signing the server certificate")?;
    write_private(&dir.join(CA_CERT_FILE), ca_cert.pem().as_bytes())?;
    write_private(&dir.join(SERVER_CERT_FILE), server_cert.pem().as_bytes())?;
    write_private(
        &dir.join(SERVER_KEY_FILE),
        server_key.serialize_pem().as_bytes(),
    )?;
    write_private(&dir.join(WORKER_TOKEN_FILE), new_token()?.as_bytes())?;
    write_private(&dir.join(ADMIN_TOKEN_FILE), new_token()?.as_bytes())?;
    Ok(SecretFiles {
        dir: dir.to_path_buf(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_rpc_of_the_proto_has_a_role() {
        let rpcs: Vec<String> = sacmrl_proto::rpc_methods()
            .into_iter()
            .map(|m| m.path)
            .collect();
        assert_eq!(rpcs.len(), 14, "{rpcs:?}");
        for rpc in &rpcs {
            assert!(
                METHOD_ACCESS.iter().any(|(p, _)| p == rpc),
                "{rpc} has no entry in METHOD_ACCESS"
            );
        }
        for (path, _) in METHOD_ACCESS {
            let ours = path.starts_with("/sacmrl.");
            assert!(
                !ours || rpcs.iter().any(|r| r == path),
                "{path} is in METHOD_ACCESS but not in the proto"
            );
        }
    }

    #[test]
    fn roles_and_refusals() {
        let t = Tokens::new("worker-token-0123456789", "admin-token-0123456789");
        let ok = |p: &str, h: &str| {
            t.check(p, Some(h.as_bytes()))
                .map(|_| ())
                .map_err(|s| s.code())
        };
        assert_eq!(t.role_of("worker-token-0123456789"), Some(Role::Worker));
        assert_eq!(t.role_of("admin-token-0123456789"), Some(Role::Admin));
        assert_eq!(t.role_of("admin-token-012345678"), None);
        let lease = "/sacmrl.v1.Scheduler/Lease";
        let scale = "/sacmrl.v1.Control/Scale";
        assert_eq!(ok(lease, "Bearer worker-token-0123456789"), Ok(()));
        assert_eq!(ok(lease, "bearer admin-token-0123456789"), Ok(()));
        assert_eq!(
            ok(scale, "Bearer worker-token-0123456789"),
            Err(tonic::Code::PermissionDenied)
        );
        assert_eq!(ok(scale, "Bearer admin-token-0123456789"), Ok(()));
        assert_eq!(ok(lease, "Bearer nope"), Err(tonic::Code::Unauthenticated));
        assert_eq!(
            ok(lease, "Basic worker-token-0123456789"),
            Err(tonic::Code::Unauthenticated)
        );
        assert_eq!(
            t.check(lease, None).map(|_| ()).map_err(|s| s.code()),
            Err(tonic::Code::Unauthenticated)
        );
        assert!(t.check("/grpc.health.v1.Health/Check", None).is_ok());
        // Not in the table: admin only.
        assert_eq!(access_of("/sacmrl.v1.Scheduler/NewThing"), Access::Admin);
        assert_eq!(
            ok("/x.Y/Z", "Bearer worker-token-0123456789"),
            Err(tonic::Code::PermissionDenied)
        );
    }

    #[test]
    fn identity_tokens_keep_their_worker_ids() {
        let named = |n: &str, t: &str| (n.to_string(), t.to_string());
        let t = Tokens::new("worker-token-0123456789", "admin-token-0123456789")
            .with_identities(&[
                named("alice", "alice-token-0123456789"),
                named("bob", "bob-token-0123456789"),
            ])
            .unwrap();
        let lease = "/sacmrl.v1.Scheduler/Lease";
        let caller = |token: &str| {
            t.check(lease, Some(format!("Bearer {token}").as_bytes()))
                .unwrap()
                .unwrap()
        };
        let alice = caller("alice-token-0123456789");
        assert_eq!(alice.role, Role::Worker);
        assert_eq!(alice.identity.as_deref(), Some("alice"));
        let shared = caller("worker-token-0123456789");
        let admin = caller("admin-token-0123456789");
        let code = |c: &Caller, id: &str| check_worker_claim(Some(c), id).map_err(|s| s.code());
        let denied = Err(tonic::Code::PermissionDenied);
        assert_eq!(code(&alice, "alice"), Ok(()));
        assert_eq!(code(&alice, "alice/host-1"), Ok(()));
        assert_eq!(code(&alice, "alicex"), denied);
        assert_eq!(code(&alice, "bob/host-1"), denied);
        assert_eq!(code(&alice, "host-1"), denied);
        assert_eq!(code(&shared, "host-1"), Ok(()));
        assert_eq!(code(&shared, "alice/host-1"), denied);
        assert_eq!(code(&shared, "bob"), denied);
        assert_eq!(code(&shared, "bobby"), Ok(()));
        assert_eq!(code(&admin, "alice/host-1"), Ok(()));
        assert!(check_worker_claim(None, "alice/host-1").is_ok());
        // The identity's token is not admin, and a wrong one is no one.
        assert_eq!(
            t.check(
                "/sacmrl.v1.Control/Scale",
                Some(b"Bearer alice-token-0123456789")
            )
            .map(|_| ())
            .map_err(|s| s.code()),
            denied
        );
        assert!(t.identify("alice-token-012345678").is_none());
        // Bad identity files are refused.
        let base = || Tokens::new("worker-token-0123456789", "admin-token-0123456789");
        for bad in [
            vec![named("a b", "alice-token-0123456789")],
            vec![named("alice/x", "alice-token-0123456789")],
            vec![named("alice", "short")],
            vec![named("alice", "worker-token-0123456789")],
            vec![
                named("alice", "alice-token-0123456789"),
                named("alice", "alice-token-9876543210"),
            ],
            vec![
                named("alice", "alice-token-0123456789"),
                named("bob", "alice-token-0123456789"),
            ],
        ] {
            assert!(base().with_identities(&bad).is_err(), "{bad:?}");
        }
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("ids");
        std::fs::write(&f, "# comment\n\nalice alice-token-0123456789\n").unwrap();
        assert_eq!(
            read_identities(&f).unwrap(),
            vec![named("alice", "alice-token-0123456789")]
        );
        std::fs::write(&f, "alice\n").unwrap();
        assert!(read_identities(&f).is_err());
    }

    #[test]
    fn loopback_addresses() {
        for a in [
            "127.0.0.1:50051",
            "localhost:1",
            "[::1]:5",
            "http://127.0.0.1:9",
            "https://localhost:9/x",
        ] {
            assert!(is_loopback(a), "{a}");
        }
        for a in [
            "0.0.0.0:50051",
            "10.0.0.1:1",
            "scheduler:50051",
            "[::]:5",
            "http://example.invalid:1",
        ] {
            assert!(!is_loopback(a), "{a}");
        }
    }

    #[test]
    fn insecure_only_on_loopback() {
        let args = SecurityArgs {
            insecure: true,
            ..Default::default()
        };
        assert!(args.server("scheduler", "127.0.0.1:0").is_ok());
        let e = args.server("scheduler", "0.0.0.0:50051").unwrap_err();
        assert!(format!("{e:#}").contains("loopback"), "{e:#}");
        assert!(args.client(&["scheduler:50051"]).is_err());
        assert!(args.client(&["127.0.0.1:50051"]).is_ok());
        let none = SecurityArgs::default();
        let e = none.server("learner", "127.0.0.1:0").unwrap_err();
        assert!(format!("{e:#}").contains("--tls-cert"), "{e:#}");
    }

    #[test]
    fn generated_secrets_are_private_and_load() {
        use std::os::unix::fs::PermissionsExt as _;
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("s");
        let names: Vec<String> = DEFAULT_SERVER_NAMES.iter().map(|s| s.to_string()).collect();
        generate_secrets(&d, &names).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&d), 0o700);
        for f in [
            CA_CERT_FILE,
            SERVER_CERT_FILE,
            SERVER_KEY_FILE,
            WORKER_TOKEN_FILE,
            ADMIN_TOKEN_FILE,
        ] {
            assert_eq!(mode(&d.join(f)), 0o600, "{f}");
        }
        let args = SecurityArgs::from_dir(&d, Role::Worker);
        let server = args.server("scheduler", "127.0.0.1:0").unwrap();
        assert!(server.is_tls());
        assert!(server.server().is_ok());
        assert!(args.client(&["127.0.0.1:1"]).unwrap().is_tls());
        let w = std::fs::read_to_string(d.join(WORKER_TOKEN_FILE)).unwrap();
        assert_eq!(w.len(), 64);
        assert_ne!(
            w,
            std::fs::read_to_string(d.join(ADMIN_TOKEN_FILE)).unwrap()
        );
    }
}
