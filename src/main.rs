//! The `pickcell` command line: parse, load config, wire the parts, run, and
//! turn errors into one clear line and an exit code. The work lives in the
//! library; the per-area command bodies are in `cli/`.

mod cli;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Controller of a vision-guided pick-and-place cell with an OWI Robotic Arm Edge.
#[derive(Parser, Debug)]
#[command(name = "pickcell", version, about, long_about = None)]
struct Cli {
    /// Cell configuration file (default: the embedded config/cell.toml)
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a cell configuration and print the effective values
    #[command(subcommand)]
    Config(cli::arm::ConfigCmd),
    /// Inverse kinematics: joint angles and motor ms from home for a tip position (table frame, cm)
    Ik(cli::arm::IkArgs),
    /// Forward kinematics: tip position (table frame, cm) and pitch for joint angles (deg)
    Fk(cli::arm::FkArgs),
    /// Draw the reachable workspace seen from above as a PNG
    Workspace(cli::arm::WorkspaceArgs),
    /// Plan the pick of an object at (X, Y) cm and its place: joints and MOVE commands
    Plan(cli::arm::PlanArgs),
    #[cfg(feature = "sim")]
    /// Run the simulated device on a pseudo-terminal until Ctrl-C (prints the pty path)
    SimDevice(cli::simdevice::SimDeviceArgs),
    /// Ask a device who it is and what it is doing
    Status(cli::link::StatusArgs),
    /// Run one motor of a device for DEG degrees (gripper: cm) or --ms milliseconds (Ctrl-C: e-stop)
    Jog(cli::link::JogArgs),
    /// Clear a device's latched emergency stop or fault (RESET); the arm's pose is then unknown
    Reset(cli::link::ResetArgs),
    #[cfg(feature = "sim")]
    /// The main job on the embedded default: the whole cell against its digital twin
    DryRun(cli::dryrun::DryRunArgs),
    /// The pick cycle against a real device and camera (Ctrl-C: e-stop)
    Pick(cli::cell::PickArgs),
    /// The operator's console: a local web page that shows the cell live and runs it
    Serve(cli::serve::ServeArgs),
    /// Print the cycle table of a recording (`--record FILE.mcap`) and write the frames of a cycle
    Replay(cli::replay::ReplayArgs),
    /// The SIFT paper's repeatability test: from home to a target and back, N times
    Repeatability(cli::cell::RepeatabilityArgs),
    #[cfg(feature = "sim")]
    /// Render pictures with the simulated camera (scenes, calibration boards)
    #[command(subcommand)]
    SimCamera(cli::simcamera::SimCameraCmd),
    /// Calibrate the camera (chessboard views), the table (pixel -> table cm) or the motors
    #[command(subcommand)]
    Calibrate(cli::vision::CalibrateCmd),
    #[cfg_attr(
        feature = "sim",
        doc = "Make SIFT model snapshots (from the simulated camera or a picture and a rectangle)"
    )]
    #[cfg_attr(
        not(feature = "sim"),
        doc = "Make SIFT model snapshots (from a picture and a rectangle)"
    )]
    SiftModel(cli::vision::SiftModelArgs),
    /// Locate objects in pictures with the SIFT or the U-Net localizer
    Locate(cli::vision::LocateArgs),
    #[cfg(feature = "sim")]
    /// Time the SIFT localizer on 320x240 simulated frames (models cached); see scripts/bench-sift.sh
    BenchSift(cli::simcamera::BenchSiftArgs),
    #[cfg_attr(
        feature = "sim",
        doc = "U-Net datasets: generate from the simulated camera, render targets from labels"
    )]
    #[cfg_attr(
        not(feature = "sim"),
        doc = "U-Net datasets: render targets from labels"
    )]
    #[command(subcommand)]
    Dataset(cli::unet::DatasetCmd),
    /// Evaluate a localizer on a labelled dataset (the U-Net paper's metrics)
    Eval(cli::unet::EvalArgs),
    /// Time the whole U-Net localization of one frame (median over many)
    BenchUnet(cli::unet::BenchArgs),
}

/// A usage error from clap as one line (its first paragraph), exit code 2;
/// `--help` and `--version` print as clap prints them.
fn parse_args() -> Result<Cli, ExitCode> {
    use clap::error::ErrorKind;
    Cli::try_parse().map_err(|e| {
        if matches!(
            e.kind(),
            ErrorKind::DisplayHelp
                | ErrorKind::DisplayVersion
                | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
        ) {
            e.exit();
        }
        let text = e.render().to_string();
        let first: Vec<&str> = text
            .lines()
            .take_while(|l| !l.trim().is_empty())
            .map(str::trim)
            .collect();
        let mut line = first.join(" ");
        // a missing argument is often asked for by one that was given
        // (`serve --seed` needs `--dry-run`): the usage line shows them
        if e.kind() == ErrorKind::MissingRequiredArgument
            && let Some(usage) = text.lines().find_map(|l| l.strip_prefix("Usage: "))
        {
            line = format!("{line}; usage: {usage}");
        }
        eprintln!(
            "pickcell: error: {} (see --help)",
            line.strip_prefix("error: ").unwrap_or(&line)
        );
        ExitCode::from(2)
    })
}

fn main() -> ExitCode {
    let cli = match parse_args() {
        Ok(c) => c,
        Err(code) => return code,
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Config(c) => cli::arm::config_cmd(c, cli.config.as_deref()),
        Command::Ik(a) => cli::arm::ik(a, cli.config.as_deref()),
        Command::Fk(a) => cli::arm::fk(a, cli.config.as_deref()),
        Command::Workspace(a) => cli::arm::workspace(a, cli.config.as_deref()),
        Command::Plan(a) => cli::arm::plan(a, cli.config.as_deref()),
        #[cfg(feature = "sim")]
        Command::SimDevice(a) => cli::simdevice::sim_device(a, cli.config.as_deref()),
        Command::Status(a) => cli::link::status(a, cli.config.as_deref()),
        Command::Jog(a) => cli::link::jog(a, cli.config.as_deref()),
        Command::Reset(a) => cli::link::reset(a, cli.config.as_deref()),
        #[cfg(feature = "sim")]
        Command::DryRun(a) => cli::dryrun::dry_run_cmd(a, cli.config.as_deref()),
        Command::Pick(a) => cli::cell::pick_cmd(a, cli.config.as_deref()),
        Command::Serve(a) => cli::serve::serve_cmd(a, cli.config.as_deref()),
        Command::Replay(a) => cli::replay::run(a),
        Command::Repeatability(a) => cli::cell::repeatability_cmd(a, cli.config.as_deref()),
        #[cfg(feature = "sim")]
        Command::SimCamera(c) => cli::simcamera::sim_camera(c, cli.config.as_deref()),
        Command::Calibrate(c) => cli::vision::calibrate(c, cli.config.as_deref()),
        Command::SiftModel(a) => cli::vision::sift_model(a, cli.config.as_deref()),
        Command::Locate(a) => cli::vision::locate(a, cli.config.as_deref()),
        #[cfg(feature = "sim")]
        Command::BenchSift(a) => cli::simcamera::bench_sift(a, cli.config.as_deref()),
        Command::Dataset(c) => cli::unet::dataset_cmd(c, cli.config.as_deref()),
        Command::Eval(a) => cli::unet::eval(a, cli.config.as_deref()),
        Command::BenchUnet(a) => cli::unet::bench(a, cli.config.as_deref()),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("pickcell: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
