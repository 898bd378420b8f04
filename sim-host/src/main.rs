//! `sim-host`: the simulator's command line.
//!
//! ```text
//! sim-host eval   --policy vision,pursuit --obstacles 3,5,7 --wind 2 --episodes 100 --seed 7 --out results/
//! sim-host render --policy pursuit --obstacles 5 --seed 7 --episode 0 --out docs/trajectory.png
//! sim-host config > my.toml
//! ```

mod cli;

use anyhow::{bail, Result};
use clap::{CommandFactory, FromArgMatches};
use cli::eval::*;
use cli::export::*;
use cli::fly::*;
use cli::reports::*;
use cli::sweep::*;
use cli::train::*;
use cli::*;
use sim_host::world::settings::SimConfig;

/// Errors print as one line, `error: what: why: …`, and exit with 1.
fn main() -> std::process::ExitCode {
    #[cfg(unix)]
    end_quietly_on_a_closed_pipe();
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// A reader that closes the pipe (`sim-host config | head -1`) ends the
/// process as it ends every Unix tool, where Rust, which ignores SIGPIPE,
/// would panic in `println!`. Links are unaffected: std's TCP sends with
/// `MSG_NOSIGNAL`, and UDP sockets and serial lines raise no SIGPIPE.
#[cfg(unix)]
fn end_quietly_on_a_closed_pipe() {
    // SAFETY: called first in `main`, before any thread exists; `SIG_DFL`
    // is a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// The error's chain joined by `: `, each cause once: a context that
/// already quotes its source (`{e}` in a message) does not repeat it.
fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !line.ends_with(&text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&text);
        }
    }
    line
}

/// clap's message without its usage lines and `--help` advice.
fn usage_error(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let first = text.lines().next().unwrap_or_default();
    first.strip_prefix("error: ").unwrap_or(first).to_string()
}

/// What every subcommand shares: negative numbers are values (`--wind -3`),
/// not flags; `-h`/`--help` print the short help (the common options, a
/// line of text each) and `--help-all` every option in full.
fn conventions(command: clap::Command) -> clap::Command {
    use clap::{Arg, ArgAction};
    command
        .allow_negative_numbers(true)
        .disable_help_flag(true)
        .arg(
            Arg::new("help")
                .short('h')
                .long("help")
                .action(ArgAction::HelpShort)
                .help("Print help (every option, in full: --help-all)"),
        )
        .arg(
            Arg::new("help-all")
                .long("help-all")
                .action(ArgAction::HelpLong)
                .help("Print help with every option, in full"),
        )
        .mut_subcommands(conventions)
}

fn run() -> Result<()> {
    let matches = match conventions(Cli::command()).try_get_matches() {
        Ok(m) => m,
        // A bad flag or value is an error like any other: one line, exit 1.
        Err(e) if e.use_stderr() => bail!("{}", usage_error(&e)),
        // --help, --version.
        Err(e) => e.exit(),
    };
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) if e.use_stderr() => bail!("{}", usage_error(&e)),
        Err(e) => e.exit(),
    };
    match cli.command {
        Command::Eval {
            world,
            policy,
            episodes,
            seed,
            out,
            no_trajectories,
        } => eval(&world, &policy, episodes, &seed, &out, !no_trajectories),
        Command::Render {
            world,
            policy,
            seed,
            episode,
            out,
        } => render_one(&world, &policy, seed, episode, &out),
        Command::Train {
            world,
            args,
            out,
            resume,
            init_from,
        } => {
            let explicit = flags_given(
                &matches,
                "train",
                &["out", "resume", "episodes", "eval_episodes", "threads"],
            );
            let resume = resume.then_some(explicit.as_slice());
            train_run(&world, &args, &out, resume, init_from.as_deref())
        }
        Command::Export {
            run,
            out,
            calibration_episodes,
            agreement_episodes,
            eval_episodes,
            sign,
        } => export(
            &run,
            &out,
            calibration_episodes,
            agreement_episodes,
            eval_episodes,
            sign.as_deref(),
        ),
        Command::Keygen { out } => keygen(&out),
        Command::SignModel { model, key, out } => sign_model(&model, &key, &out),
        Command::UpgradeModel { model, out } => upgrade_model(&model, &out),
        Command::Fly {
            world,
            link,
            model,
            model_key,
            seed,
            episode,
            out,
        } => fly_one(
            &world,
            &link,
            &model,
            model_key.as_deref(),
            seed,
            episode,
            &out,
        ),
        Command::DeviceReport { out } => device_report(&out),
        Command::TrainingSpeed {
            criterion,
            run,
            baseline_run,
            out,
        } => {
            use sim_host::report::training_speed::{curve_figure, markdown};
            let md = markdown(&criterion, run.as_deref(), baseline_run.as_deref())?;
            if let (Some(run), Some(old)) = (&run, &baseline_run) {
                curve_figure(run, old, &out.join("training-curves.png"))?;
            }
            let path = out.join("training-speed.md");
            sim_host::output::write_text(&path, &md)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::LinkFaults {
            steps,
            seeds,
            speedup,
            model,
            out,
        } => link_faults(steps, seeds, speedup, &model, &out),
        Command::Identify {
            connect,
            recording,
            autopilot,
            steps,
            seed,
            out,
        } => cli::dynamics::identify(&cli::dynamics::IdentifyArgs {
            connect: connect.as_deref(),
            recordings: &recording,
            autopilot: &autopilot,
            steps,
            seed,
            out: &out,
        }),
        Command::DynamicsReport {
            model,
            specialist,
            retrained,
            episodes,
            out,
        } => cli::dynamics::dynamics_report(&cli::dynamics::DynamicsReportArgs {
            model: &model,
            specialist: &specialist,
            retrained: &retrained,
            episodes,
            out: &out,
        }),
        Command::Readme => readme(),
        Command::FilterCheck {
            config,
            obstacles,
            wind,
            episodes,
            seed,
            threads,
            out,
        } => filter_check(
            config.path(),
            &obstacles,
            &wind,
            episodes,
            seed,
            threads,
            &out,
        ),
        Command::Paper {
            config,
            episodes,
            seed,
            out,
        } => paper(config.path(), episodes, seed, &out),
        Command::Bound {
            config,
            episodes,
            seed,
            threads,
            out,
        } => cli::probe::bound(config.path(), episodes, seed, threads, &out),
        Command::Probe {
            config,
            policy,
            episodes,
            seed,
            out,
        } => cli::probe::probe(config.path(), &policy, episodes, seed, &out),
        Command::Sweep { action } => sweep(action),
        Command::Config => {
            print!("{}", toml::to_string(&SimConfig::default())?);
            Ok(())
        }
    }
}
