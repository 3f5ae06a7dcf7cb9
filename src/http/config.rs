//! `facesynth serve` options: flags, each also read from its `FACESYNTH_*` variable.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use axum::http::HeaderValue;

use crate::http::auth::ApiKeys;
use crate::http::web::Site;

/// How much longer than the request timeout a shutdown waits for requests in flight.
pub const SHUTDOWN_MARGIN_MS: u64 = 5_000;
/// The header read timeout unless set (slow-header clients are cut off after it).
const DEFAULT_HEADER_READ_TIMEOUT_MS: u64 = 10_000;
/// The longest drain a shutdown may be told to hold before it stops accepting.
pub const MAX_SHUTDOWN_DELAY_MS: u64 = 60_000;

/// Log line format.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFormat {
    #[default]
    Text,
    Json,
}

/// `facesynth serve` options.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    /// Model bundle to serve [default: models/default.facesynth, built first when missing].
    #[arg(long, env = "FACESYNTH_BUNDLE")]
    pub bundle: Option<PathBuf>,
    /// Address to listen on; port 0 takes a free port (the "listening on" log line names it).
    #[arg(long, env = "FACESYNTH_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: String,
    /// Synthesis requests served at once; more are refused with 503 at once [default: 8 × cores: the pool runs `workers` at a time and the rest wait a few milliseconds in a bounded queue].
    #[arg(long, env = "FACESYNTH_MAX_CONCURRENCY")]
    pub max_concurrency: Option<usize>,
    /// Threads of the synthesis pool [default: cores].
    #[arg(long, env = "FACESYNTH_WORKERS")]
    pub workers: Option<usize>,
    /// Longest a request may take before it is answered 504 (408 while the service
    /// waits for more of its body).
    #[arg(long, env = "FACESYNTH_REQUEST_TIMEOUT_MS", default_value_t = 10_000)]
    pub request_timeout_ms: u64,
    /// Longest a client may take to send a request's head (request line and headers, from
    /// the moment the server starts reading it; also how long an idle keep-alive connection
    /// stays open); the connection is then closed without an answer. At most the request
    /// timeout + 5 s [default: 10 s, or the request timeout + 5 s when that is shorter].
    #[arg(long, env = "FACESYNTH_HEADER_READ_TIMEOUT_MS")]
    pub header_read_timeout_ms: Option<u64>,
    /// After SIGTERM or Ctrl-C, how long to go on serving with `/readyz` answering 503
    /// (`shutting-down`) and every answer closing its connection, so that a load balancer
    /// that health-checks takes the replica out before its listener closes; a second
    /// signal ends the delay. At most 60000 [default: 0, stop accepting at once].
    #[arg(long, env = "FACESYNTH_SHUTDOWN_DELAY_MS", default_value_t = 0)]
    pub shutdown_delay_ms: u64,
    /// File of API keys (one per line, `#` comments); when given, `/v1/*` needs one.
    #[arg(long, env = "FACESYNTH_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,
    /// Origins allowed by CORS, comma-separated, or `*` for any; none by default.
    #[arg(long, env = "FACESYNTH_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Folder of the built web page served at `/` (index.html, assets/); it must hold one [default: web/dist; when that is missing and web/package.json is next to it, it is built with npm in the background and `/` serves a placeholder page meanwhile].
    #[arg(long, env = "FACESYNTH_WEB_DIR")]
    pub web_dir: Option<PathBuf>,
    /// Log format (lines on stderr; the level is set with RUST_LOG, default info).
    #[arg(long, env = "FACESYNTH_LOG", value_enum, default_value_t = LogFormat::Text)]
    pub log: LogFormat,
}

/// Which cross-origin callers may read the responses.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Cors {
    /// No CORS headers at all.
    #[default]
    Off,
    Any,
    Origins(Vec<HeaderValue>),
}

/// The service's settings (everything but where to listen and what to serve).
#[derive(Debug, Clone)]
pub struct Config {
    pub max_concurrency: usize,
    pub workers: usize,
    pub request_timeout: Duration,
    /// A connection whose request head is not complete after this is closed.
    pub header_read_timeout: Duration,
    /// How long a shutdown keeps serving, not ready, before it stops accepting.
    pub shutdown_delay: Duration,
    pub api_keys: Option<ApiKeys>,
    pub cors: Cors,
    /// What `/` and `/assets/*` serve (the placeholder page by default).
    pub web: Site,
}

pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Default for Config {
    fn default() -> Self {
        Config {
            max_concurrency: 8 * cores(),
            workers: cores(),
            request_timeout: Duration::from_millis(10_000),
            header_read_timeout: Duration::from_millis(DEFAULT_HEADER_READ_TIMEOUT_MS),
            shutdown_delay: Duration::ZERO,
            api_keys: None,
            cors: Cors::Off,
            web: Site::placeholder(),
        }
    }
}

impl Cors {
    pub fn parse(origins: &[String]) -> anyhow::Result<Cors> {
        let origins: Vec<&str> = origins.iter().map(|o| o.trim()).filter(|o| !o.is_empty()).collect();
        if origins.is_empty() {
            return Ok(Cors::Off);
        }
        if origins.contains(&"*") {
            return Ok(Cors::Any);
        }
        let values = origins
            .iter()
            .map(|o| {
                if !(o.starts_with("http://") || o.starts_with("https://")) || o.ends_with('/') {
                    anyhow::bail!("CORS origin `{o}` is not an origin like https://example.org (scheme, host, port)");
                }
                HeaderValue::from_str(o).with_context(|| format!("CORS origin `{o}`"))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(Cors::Origins(values))
    }
}

impl Config {
    pub fn from_args(args: &ServeArgs) -> anyhow::Result<Config> {
        let defaults = Config::default();
        let positive = |v: Option<usize>, default: usize, name: &str| match v {
            Some(0) => Err(anyhow::anyhow!("{name} must be at least 1")),
            Some(n) => Ok(n),
            None => Ok(default),
        };
        if args.request_timeout_ms == 0 {
            anyhow::bail!("--request-timeout-ms (FACESYNTH_REQUEST_TIMEOUT_MS) must be at least 1");
        }
        // A connection that has not sent its first request head yet is closed only by the
        // header timeout, and shutdown waits at most the request timeout + 5 s (`serve`).
        let header_limit = args.request_timeout_ms.saturating_add(SHUTDOWN_MARGIN_MS);
        let header_read_timeout_ms = match args.header_read_timeout_ms {
            None => DEFAULT_HEADER_READ_TIMEOUT_MS.min(header_limit),
            Some(0) => anyhow::bail!("--header-read-timeout-ms (FACESYNTH_HEADER_READ_TIMEOUT_MS) must be at least 1"),
            Some(ms) if ms > header_limit => anyhow::bail!(
                "--header-read-timeout-ms (FACESYNTH_HEADER_READ_TIMEOUT_MS, {ms} ms) must be at most the request timeout + \
                 {SHUTDOWN_MARGIN_MS} ({header_limit} ms): a shutdown waits that long at most, and a \
                 connection still sending its request head would hold it to the end"
            ),
            Some(ms) => ms,
        };
        if args.shutdown_delay_ms > MAX_SHUTDOWN_DELAY_MS {
            anyhow::bail!(
                "--shutdown-delay-ms (FACESYNTH_SHUTDOWN_DELAY_MS, {} ms) must be at most {MAX_SHUTDOWN_DELAY_MS} ms: a \
                 load balancer that checks every few seconds has taken the replica out long before",
                args.shutdown_delay_ms
            );
        }
        Ok(Config {
            max_concurrency: positive(
                args.max_concurrency,
                defaults.max_concurrency,
                "--max-concurrency (FACESYNTH_MAX_CONCURRENCY)",
            )?,
            workers: positive(args.workers, defaults.workers, "--workers (FACESYNTH_WORKERS)")?,
            request_timeout: Duration::from_millis(args.request_timeout_ms),
            header_read_timeout: Duration::from_millis(header_read_timeout_ms),
            shutdown_delay: Duration::from_millis(args.shutdown_delay_ms),
            api_keys: args.api_keys_file.as_deref().map(ApiKeys::load).transpose()?,
            cors: Cors::parse(&args.cors_origins)?,
            web: Site::from_arg(args.web_dir.as_deref())?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    #[test]
    fn flags_defaults_and_cors() {
        let cli =
            Cli::try_parse_from(["x", "--addr", "127.0.0.1:0", "--cors-origins", "http://a.test,https://b.test:8443"])
                .unwrap();
        assert_eq!(cli.serve.addr, "127.0.0.1:0");
        let config = Config::from_args(&cli.serve).unwrap();
        assert_eq!(config.workers, cores());
        assert_eq!(config.max_concurrency, 8 * cores());
        assert_eq!(config.request_timeout, Duration::from_secs(10));
        assert_eq!(config.header_read_timeout, Duration::from_secs(10));
        assert!(matches!(config.cors, Cors::Origins(ref o) if o.len() == 2));
        assert_eq!(Cors::parse(&["*".into()]).unwrap(), Cors::Any);
        assert_eq!(Cors::parse(&["".into()]).unwrap(), Cors::Off);
        assert!(Cors::parse(&["a.test".into()]).is_err());
        let cli = Cli::try_parse_from(["x", "--workers", "0"]).unwrap();
        assert!(Config::from_args(&cli.serve).is_err());
    }

    #[test]
    fn the_header_read_timeout_is_set_in_milliseconds_and_never_0() {
        let cli = Cli::try_parse_from(["x", "--header-read-timeout-ms", "1500"]).unwrap();
        assert_eq!(Config::from_args(&cli.serve).unwrap().header_read_timeout, Duration::from_millis(1500));
        let cli = Cli::try_parse_from(["x", "--header-read-timeout-ms", "0"]).unwrap();
        let e = Config::from_args(&cli.serve).unwrap_err().to_string();
        assert!(e.contains("FACESYNTH_HEADER_READ_TIMEOUT_MS"), "{e}");
        let cli = Cli::try_parse_from(["x", "--header-read-timeout-ms", "15000"]).unwrap();
        assert_eq!(Config::from_args(&cli.serve).unwrap().header_read_timeout, Duration::from_secs(15));
        let cli = Cli::try_parse_from(["x", "--header-read-timeout-ms", "15001"]).unwrap();
        let e = Config::from_args(&cli.serve).unwrap_err().to_string();
        assert!(
            e.contains("--header-read-timeout-ms") && e.contains("at most the request timeout + 5000 (15000 ms)"),
            "{e}"
        );
        // Unset, it follows a short request timeout down.
        let cli = Cli::try_parse_from(["x", "--request-timeout-ms", "400"]).unwrap();
        assert_eq!(Config::from_args(&cli.serve).unwrap().header_read_timeout, Duration::from_millis(5400));
    }

    #[test]
    fn the_shutdown_delay_is_off_by_default_and_bounded() {
        let cli = Cli::try_parse_from(["x"]).unwrap();
        assert_eq!(Config::from_args(&cli.serve).unwrap().shutdown_delay, Duration::ZERO);
        let cli = Cli::try_parse_from(["x", "--shutdown-delay-ms", "60000"]).unwrap();
        assert_eq!(Config::from_args(&cli.serve).unwrap().shutdown_delay, Duration::from_secs(60));
        let cli = Cli::try_parse_from(["x", "--shutdown-delay-ms", "60001"]).unwrap();
        let e = Config::from_args(&cli.serve).unwrap_err().to_string();
        assert!(e.contains("FACESYNTH_SHUTDOWN_DELAY_MS") && e.contains("at most 60000 ms"), "{e}");
    }
}
