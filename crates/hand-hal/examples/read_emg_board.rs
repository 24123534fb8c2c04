//! Reads the paper's EMG board on a Linux I2C bus and prints one frame per line.
//!
//! `cargo run -p hand-hal --features linux --example read_emg_board -- /dev/i2c-1 [frames]`

use hand_hal::boards::EmgBoard;
use hand_hal::linux::open_bus;

fn main() -> std::process::ExitCode {
    let mut args = std::env::args().skip(1);
    let bus_path = args.next().unwrap_or_else(|| "/dev/i2c-1".to_string());
    let frames: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(20);
    let run = || -> Result<(), hand_hal::boards::BoardError> {
        let mut bus = open_bus(&bus_path)?;
        let board = EmgBoard::<8>::paper();
        board.start(&mut bus, &bus_path)?;
        let mut frame = [0.0f32; 8];
        for _ in 0..frames {
            board.read_frame(&mut bus, &bus_path, &mut frame)?;
            println!("{}", frame.iter().map(|v| format!("{v:9.5}")).collect::<Vec<_>>().join(" "));
        }
        Ok(())
    };
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
