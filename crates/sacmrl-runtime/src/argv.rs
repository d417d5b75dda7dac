//! A role's command line from its parsed arguments: what a supervisor (`sacmrl train`) passes
//! to the processes it starts. Each role's `*Cli` struct is the one place its flags are named;
//! [`to_argv`] reads their long names from the clap definition and the values from the struct
//! (through serde), so the supervisor never spells a flag as a string.
//!
//! The struct derives `serde::Serialize` with the field names clap uses as argument ids (the
//! default) and `#[serde(skip)]` on what travels another way (the security arguments, in
//! `SACMRL_*` variables). A role's test parses the result back ([`from_argv`]) to prove the
//! round trip.

use anyhow::{Context as _, anyhow, bail};
use clap::{ArgAction, Args, FromArgMatches};
use serde::Serialize;
use serde_json::Value;

/// `--long=value` for every field of `cli` that has a value: `None` fields are left out, `true`
/// flags (`SetTrue`) are given bare and `false` ones not at all.
pub fn to_argv<T: Args + Serialize>(cli: &T) -> anyhow::Result<Vec<String>> {
    let cmd = T::augment_args(clap::Command::new("role"));
    let Value::Object(mut fields) =
        serde_json::to_value(cli).context("serialising the arguments")?
    else {
        bail!("the arguments do not serialise as a struct");
    };
    let mut argv = Vec::new();
    // In the order the struct declares its arguments.
    for arg in cmd.get_arguments() {
        let name = arg.get_id().as_str();
        let Some(value) = fields.remove(name) else {
            continue;
        };
        let long = arg
            .get_long()
            .ok_or_else(|| anyhow!("argument `{name}` has no long flag"))?;
        let flag_value = match (value, arg.get_action()) {
            (Value::Null, _) => None,
            (Value::Bool(set), ArgAction::SetTrue) => {
                if set {
                    argv.push(format!("--{long}"));
                }
                None
            }
            (Value::Bool(b), _) => Some(b.to_string()),
            (Value::Number(n), _) => Some(n.to_string()),
            (Value::String(s), _) => Some(s),
            (other, _) => bail!("argument `{name}`: {other} has no command-line form"),
        };
        if let Some(v) = flag_value {
            argv.push(format!("--{long}={v}"));
        }
    }
    if let Some(name) = fields.keys().next() {
        bail!("field `{name}` is not a command-line argument");
    }
    Ok(argv)
}

/// Parses `argv` (no program name) as the arguments `T`, as the role's process would.
pub fn from_argv<T: Args + FromArgMatches>(argv: &[String]) -> anyhow::Result<T> {
    let matches = T::augment_args(clap::Command::new("role").no_binary_name(true))
        .try_get_matches_from(argv)?;
    Ok(T::from_arg_matches(&matches)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq, clap::ValueEnum, Serialize)]
    #[serde(rename_all = "kebab-case")]
    enum Mode {
        Fast,
        VerySlow,
    }

    #[derive(Debug, PartialEq, clap::Args, Serialize)]
    struct Role {
        #[arg(long)]
        config: std::path::PathBuf,
        #[arg(long, default_value = "127.0.0.1:0")]
        listen_addr: String,
        #[arg(long)]
        ready_file: Option<std::path::PathBuf>,
        #[arg(long, default_value_t = 3)]
        count: u64,
        #[arg(long, default_value_t = true, action = ArgAction::Set)]
        shm: bool,
        #[arg(long)]
        insecure: bool,
        #[arg(long, value_enum, default_value_t = Mode::Fast)]
        mode: Mode,
        #[arg(long, allow_negative_numbers = true)]
        offset: Option<i64>,
        #[arg(skip)]
        #[serde(skip)]
        not_a_flag: u8,
    }

    #[test]
    fn arguments_round_trip_through_their_command_line() {
        let role = Role {
            config: "runs/a b/config.toml".into(),
            listen_addr: "0.0.0.0:50051".into(),
            ready_file: None,
            count: 7,
            shm: false,
            insecure: true,
            mode: Mode::VerySlow,
            offset: Some(-5),
            not_a_flag: 0,
        };
        let argv = to_argv(&role).unwrap();
        assert_eq!(
            argv,
            [
                "--config=runs/a b/config.toml",
                "--listen-addr=0.0.0.0:50051",
                "--count=7",
                "--shm=false",
                "--insecure",
                "--mode=very-slow",
                "--offset=-5",
            ]
        );
        assert_eq!(from_argv::<Role>(&argv).unwrap(), role);
    }

    #[test]
    fn a_field_without_a_flag_is_an_error() {
        #[derive(Debug, clap::Args, Serialize)]
        struct Bad {
            #[arg(long)]
            a: u32,
            #[arg(skip)]
            b: u32,
        }
        let e = to_argv(&Bad { a: 1, b: 2 }).unwrap_err();
        assert!(e.to_string().contains("`b`"), "{e}");
    }
}
