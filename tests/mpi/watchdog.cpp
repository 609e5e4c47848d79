// The failure paths of pipeline/distributed.h, one per run under `mpirun -np 2`
// (tests/mpi/CMakeLists.txt checks the exit status and the message):
//   hang  rank 1 stops calling collectives; rank 0's watchdog must throw within the
//         timeout, naming the call, and the job must end with an error (no hang).
//   die   rank 1 exits in the middle of training; the job must end with an error.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string>
#include <thread>

#include "pipeline/distributed.h"

int main(int argc, char** argv) {
  using cullnet::pipeline::Communicator;
  const std::string mode = argc > 1 ? argv[1] : "";
  if (mode != "hang" && mode != "die") {
    std::fprintf(stderr, "usage: mpi_watchdog hang|die\n");
    return 2;
  }
  try {
    cullnet::pipeline::CommunicatorOptions o;
    o.timeout_s = 2;
    Communicator comm(Communicator::Launch::kFromEnvironment, o);
    if (comm.size() != 2) throw std::runtime_error("run me under mpirun -np 2");
    cullnet::nn::Parameter p;
    p.init(cullnet::nn::Shape{1000}, true);
    const std::vector<cullnet::nn::NamedTensor> tensors = {{"p", &p.value, &p}};
    comm.broadcast(tensors);
    for (int step = 0; step < 5; ++step) {
      if (comm.rank() == 1 && step == 2) {
        if (mode == "die") {
          std::fprintf(stderr, "mpi_watchdog: rank 1 exits at step 2\n");
          std::_Exit(3);
        }
        std::this_thread::sleep_for(std::chrono::seconds(30));  // hangs; killed by mpirun
        return 0;
      }
      comm.average_gradients(tensors);
    }
    std::printf("mpi_watchdog: rank %d finished all steps (unexpected)\n", comm.rank());
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "mpi_watchdog: error: %s\n", e.what());
    return 1;
  }
}
