//! `sacmrl secrets generate`: the TLS material and tokens of a cluster (docker compose,
//! Kubernetes, remote workers), with the same generator `sacmrl train` uses per run.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

#[derive(Debug, Subcommand)]
pub enum SecretsCommand {
    /// Write a self-signed CA (`ca.pem`), a server certificate and key it signed
    /// (`server.pem`, `server.key`), a worker token and an admin token (`worker.token`,
    /// `admin.token`) into a directory; every file mode 0600, the directory 0700.
    Generate(GenerateArgs),
}

#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// The directory to write (created when missing).
    #[arg(long)]
    pub out: PathBuf,
    /// A further name (DNS name or IP address) the server certificate is valid for (the host
    /// remote workers dial); repeat for more. Always included: localhost, 127.0.0.1, ::1 and
    /// the service names of docker compose and of the Kubernetes manifests.
    #[arg(long = "name")]
    pub names: Vec<String>,
    /// Give the files to this user (`UID` or `UID:GID`), e.g. 10001, the user of the images,
    /// for docker compose, whose secrets are the host's files as they are. Needs root.
    #[arg(long)]
    pub owner: Option<String>,
    /// A worker identity to make a token for (`worker-NAME.token`), all of them listed in
    /// `worker-identities` for the servers' `--worker-identities-file`: the token of NAME may
    /// use only the worker ids NAME and NAME/... (give the worker `--worker-id NAME/...`), and
    /// no other token may use them. Repeat for more.
    #[arg(long = "worker-identity", value_name = "NAME")]
    pub worker_identities: Vec<String>,
    /// Replace the secrets a directory already holds.
    #[arg(long)]
    pub force: bool,
}

pub fn run(cmd: SecretsCommand) -> Result<()> {
    match cmd {
        SecretsCommand::Generate(args) => generate(args),
    }
}

fn generate(args: GenerateArgs) -> Result<()> {
    use sacmrl_runtime::security as sec;
    let files = [
        sec::CA_CERT_FILE,
        sec::SERVER_CERT_FILE,
        sec::SERVER_KEY_FILE,
        sec::WORKER_TOKEN_FILE,
        sec::ADMIN_TOKEN_FILE,
    ];
    if !args.force && files.iter().any(|f| args.out.join(f).exists()) {
        bail!(
            "`{}` already holds secrets; --force replaces them (every client then needs the \
             new CA and tokens)",
            args.out.display()
        );
    }
    let owner = args.owner.as_deref().map(parse_owner).transpose()?;
    let mut names: Vec<String> = sec::DEFAULT_SERVER_NAMES
        .iter()
        .map(|s| s.to_string())
        .collect();
    for n in &args.names {
        if !names.contains(n) {
            names.push(n.clone());
        }
    }
    // Checked before anything is written.
    sec::check_identity_names(args.worker_identities.iter().map(String::as_str))
        .context("--worker-identity")?;
    sec::generate_secrets(&args.out, &names)?;
    let mut files: Vec<String> = files.iter().map(|f| f.to_string()).collect();
    if !args.worker_identities.is_empty() {
        files.extend(sec::generate_identities(
            &args.out,
            &args.worker_identities,
        )?);
    }
    if let Some((uid, gid)) = owner {
        for f in &files {
            let p = args.out.join(f);
            std::os::unix::fs::chown(&p, Some(uid), Some(gid))
                .with_context(|| format!("giving {} to {uid}:{gid}", p.display()))?;
        }
    }
    println!(
        "wrote {}/{{{}}} for {}",
        args.out.display(),
        files.join(","),
        names.join(", ")
    );
    println!(
        "remote workers need ca.pem and worker.token (--tls-ca, --token-file); keep server.key \
         and admin.token on the servers and with the operators"
    );
    if !args.worker_identities.is_empty() {
        println!(
            "worker identities: give the servers --worker-identities-file {}/{}; the worker of \
             identity NAME gets worker-NAME.token and --worker-id NAME/<anything>",
            args.out.display(),
            sec::WORKER_IDENTITIES_FILE
        );
    }
    Ok(())
}

fn parse_owner(s: &str) -> Result<(u32, u32)> {
    let (u, g) = s.split_once(':').unwrap_or((s, s));
    let n = |x: &str| {
        x.parse::<u32>()
            .with_context(|| format!("--owner `{s}`: a numeric UID or UID:GID"))
    };
    Ok((n(u)?, n(g)?))
}
