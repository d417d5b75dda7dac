//! Logging of every sacmrl process: to stderr, filtered by `RUST_LOG` (default `info`), with the
//! process's role on every line, as text for a terminal or as one JSON object per line for a
//! cluster's log collector (`--log-format json`, or `SACMRL_LOG_FORMAT=json`).
//!
//! The JSON line: `timestamp` (RFC 3339, UTC), `level`, `role`, `target` (the module),
//! `message`, `fields` (the event's other fields, numbers and booleans as such, everything else
//! as its `Debug` text) and `spans` (the names of the spans the event is in, outermost first).
//! tracing-subscriber's own JSON formatter has no place for a constant field such as the role,
//! hence this small formatter on top of its `FormatEvent` interface.

use std::fmt;
use std::sync::OnceLock;

use serde_json::{Map, Value};
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::fmt::FmtContext;
use tracing_subscriber::fmt::format::{self, FormatEvent, FormatFields, Writer};
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::registry::LookupSpan;

/// The environment variable of `--log-format`; a supervisor sets it for the processes it starts.
pub const LOG_FORMAT_ENV: &str = "SACMRL_LOG_FORMAT";

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines (coloured on a terminal).
    #[default]
    Text,
    /// One JSON object per line.
    Json,
}

impl LogFormat {
    /// The name `--log-format` takes.
    pub fn label(self) -> &'static str {
        match self {
            Self::Text => "text",
            Self::Json => "json",
        }
    }
}

/// The `--log-format` flag, for a process's top-level command line (`#[command(flatten)]`).
#[derive(Debug, Clone, clap::Args)]
pub struct LogArgs {
    /// Log lines as text or as one JSON object per line (for a cluster's log collector).
    #[arg(long, global = true, value_enum, env = LOG_FORMAT_ENV, default_value = "text")]
    pub log_format: LogFormat,
}

static FORMAT: OnceLock<LogFormat> = OnceLock::new();

/// Makes the child process `cmd` log in the format this process logs in (text until
/// [`init_tracing`] ran), through [`LOG_FORMAT_ENV`].
pub fn pass_log_format(cmd: &mut std::process::Command) -> &mut std::process::Command {
    let format = FORMAT.get().copied().unwrap_or_default();
    cmd.env(LOG_FORMAT_ENV, format.label())
}

/// Logs to stderr, filtered by `RUST_LOG` (default `info`), with `role` on every line. The first
/// call wins; later ones change nothing.
pub fn init_tracing(role: &'static str, format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let installed = match format {
        LogFormat::Text => builder
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .event_format(RoleText::new(role))
            .try_init(),
        LogFormat::Json => builder
            .with_ansi(false)
            .event_format(RoleJson { role })
            .try_init(),
    };
    if installed.is_ok() {
        let _ = FORMAT.set(format);
    }
}

/// tracing-subscriber's full text format (without the target), after `role` and a space.
#[derive(Debug)]
struct RoleText {
    role: &'static str,
    inner: format::Format<format::Full, SystemTime>,
}

impl RoleText {
    fn new(role: &'static str) -> Self {
        Self {
            role,
            inner: format::Format::default().with_target(false),
        }
    }
}

impl<S, N> FormatEvent<S, N> for RoleText
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        write!(writer, "{} ", self.role)?;
        self.inner.format_event(ctx, writer, event)
    }
}

/// One JSON object per event (the keys are in the module docs).
#[derive(Debug)]
struct RoleJson {
    role: &'static str,
}

impl<S, N> FormatEvent<S, N> for RoleJson
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let mut timestamp = String::new();
        SystemTime.format_time(&mut Writer::new(&mut timestamp))?;
        let mut fields = JsonFields::default();
        event.record(&mut fields);
        let mut fields = fields.0;
        let meta = event.metadata();
        // A `log` crate record (rustls, ...) arrives with target `log` and its own target in a
        // `log.target` field: report that one, and drop the other `log.*` fields.
        let target = match fields.remove("log.target") {
            Some(Value::String(t)) => t,
            _ => meta.target().to_owned(),
        };
        fields.retain(|k, _| !k.starts_with("log."));
        let mut line = Map::new();
        line.insert("timestamp".into(), Value::String(timestamp));
        line.insert("level".into(), Value::String(meta.level().as_str().into()));
        line.insert("role".into(), Value::String(self.role.into()));
        line.insert("target".into(), Value::String(target));
        if let Some(message) = fields.remove("message") {
            line.insert("message".into(), message);
        }
        line.insert("fields".into(), Value::Object(fields));
        let spans: Vec<Value> = ctx
            .event_scope()
            .map(|scope| {
                scope
                    .from_root()
                    .map(|span| Value::String(span.name().into()))
                    .collect()
            })
            .unwrap_or_default();
        line.insert("spans".into(), Value::Array(spans));
        writeln!(writer, "{}", Value::Object(line))
    }
}

/// An event's fields as JSON values.
#[derive(Default)]
struct JsonFields(Map<String, Value>);

impl Visit for JsonFields {
    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        self.0
            .insert(field.name().into(), Value::String(format!("{value:?}")));
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        self.0
            .insert(field.name().into(), Value::String(value.into()));
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        self.0.insert(field.name().into(), Value::from(value));
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        self.0.insert(field.name().into(), Value::from(value));
    }
    fn record_bool(&mut self, field: &Field, value: bool) {
        self.0.insert(field.name().into(), Value::Bool(value));
    }
    fn record_f64(&mut self, field: &Field, value: f64) {
        // JSON has no NaN or infinity: those stay text.
        let v = serde_json::Number::from_f64(value)
            .map_or_else(|| Value::String(value.to_string()), Value::Number);
        self.0.insert(field.name().into(), v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Buffer(Arc<Mutex<Vec<u8>>>);

    impl io::Write for Buffer {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    fn logged<E>(format: E, emit: impl FnOnce()) -> String
    where
        E: FormatEvent<tracing_subscriber::Registry, format::DefaultFields> + Send + Sync + 'static,
    {
        let buffer = Buffer::default();
        let sink = buffer.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_ansi(false)
            .with_writer(move || sink.clone())
            .event_format(format)
            .finish();
        tracing::subscriber::with_default(subscriber, emit);
        String::from_utf8(buffer.0.lock().unwrap().clone()).unwrap()
    }

    #[test]
    fn json_lines_carry_role_message_fields_and_spans() {
        let out = logged(RoleJson { role: "learner" }, || {
            let span = tracing::info_span!("update", n = 3);
            let _g = span.enter();
            tracing::warn!(
                worker = "w1",
                steps = 42u64,
                delta = -1i64,
                ok = true,
                rate = 0.5,
                bad = f64::NAN,
                "push refused"
            );
            tracing::info!("second");
            // What a `log` record looks like once tracing-log has turned it into an event.
            tracing::info!(log.target = "rustls::hs", log.line = 5u64, "from log");
        });
        let lines: Vec<Value> = out
            .lines()
            .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
            .collect();
        assert_eq!(lines.len(), 3, "{out}");
        let first = &lines[0];
        assert_eq!(first["level"], "WARN");
        assert_eq!(first["role"], "learner");
        assert_eq!(first["message"], "push refused");
        assert_eq!(first["fields"]["worker"], "w1");
        assert_eq!(first["fields"]["steps"], 42);
        assert_eq!(first["fields"]["delta"], -1);
        assert_eq!(first["fields"]["ok"], true);
        assert_eq!(first["fields"]["rate"], 0.5);
        assert_eq!(first["fields"]["bad"], "NaN");
        assert_eq!(first["spans"], serde_json::json!(["update"]));
        assert!(first["target"].as_str().unwrap().contains("logging"));
        assert!(first["timestamp"].as_str().unwrap().ends_with('Z'));
        assert_eq!(lines[1]["message"], "second");
        assert_eq!(lines[1]["fields"], serde_json::json!({}));
        assert_eq!(lines[2]["target"], "rustls::hs");
        assert_eq!(lines[2]["fields"], serde_json::json!({}));
    }

    #[test]
    fn text_lines_start_with_the_role() {
        let out = logged(RoleText::new("scheduler"), || {
            tracing::info!(task = 7u64, "leased");
        });
        let line = out.lines().next().expect("a line");
        assert!(line.starts_with("scheduler "), "{line}");
        assert!(line.contains("INFO"), "{line}");
        assert!(line.contains("leased task=7"), "{line}");
    }
}
