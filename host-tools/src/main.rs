fn main() {
    println!("foresight: CLI under construction");
}
